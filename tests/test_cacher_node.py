"""compensation_cacher as a process: writes tables and exits; bad input fails with a reason."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np

from excavator_control.core.table import load_table


def _env(tmp_path):
    env = dict(os.environ)
    env.pop("_ROS_WHEELS_BOOTSTRAP_COMPLETE", None)
    env["ROS_LOG_DIR"] = str(tmp_path / "log")
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    return env


def _run(tmp_path, *params, cwd=None):
    cmd = [sys.executable, "-m", "excavator_control.nodes.compensation_cacher", "--ros-args"]
    for p in params:
        cmd += ["-p", p]
    return subprocess.run(
        cmd, cwd=cwd or tmp_path, env=_env(tmp_path), capture_output=True, text=True, timeout=120
    )


def test_cacher_writes_identical_tables_for_identical_inputs(tmp_path):
    r1 = _run(tmp_path, "trajectories:=[hold_test]", f"table_dir:={tmp_path / 'a'}")
    assert r1.returncode == 0, r1.stderr
    r2 = _run(tmp_path, "trajectories:=[hold_test]", f"table_dir:={tmp_path / 'b'}")
    assert r2.returncode == 0, r2.stderr
    (fa,) = list((tmp_path / "a").glob("*.fftable.npz"))
    (fb,) = list((tmp_path / "b").glob("*.fftable.npz"))
    assert fa.name == fb.name
    ta, tb = load_table(fa), load_table(fb)
    assert np.array_equal(ta.effort_nm, tb.effort_nm)
    assert ta.trajectory_name == "hold_test"
    assert ta.rate_hz == 500.0
    assert "100%" in r1.stderr or "100%" in r1.stdout


def test_cacher_stiff_12hz_cache_differs_in_name_and_controller(tmp_path):
    r = _run(
        tmp_path,
        "trajectories:=[hold_test]",
        f"table_dir:={tmp_path}",
        "natural_frequency_hz:=12.0",
        "compliant:=false",
    )
    assert r.returncode == 0, r.stderr
    (f,) = list(tmp_path.glob("*.fftable.npz"))
    t = load_table(f)
    assert t.controller["natural_frequency_hz"] == [12.0, 12.0, 12.0]
    assert t.controller["compliance"] is None


def test_cacher_unknown_trajectory_fails_naming_it(tmp_path):
    r = _run(tmp_path, "trajectories:=[no_such_traj]", f"table_dir:={tmp_path}")
    assert r.returncode == 1
    assert "no_such_traj" in r.stderr and "available" in r.stderr
    assert not list(tmp_path.glob("*.fftable.npz"))


def test_cacher_bad_parameter_fails_naming_it(tmp_path):
    r = _run(tmp_path, "trajectories:=[hold_test]", "rate_hz:=-5.0", f"table_dir:={tmp_path}")
    assert r.returncode == 1
    assert "rate_hz" in r.stderr
