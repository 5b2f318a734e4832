"""excavator_experiments as a tool for variants: --only, --trajectory, --config-dir (its
hardware_interface.yaml and osc_controller.yaml are what the offline chain runs with). ROS-free.

Small runs only: E4 on the 2 s ``hold_test`` path (a cache and four closed-loop runs).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import yaml

from excavator_control.core.paths import config_dir
from excavator_sim.tools import experiments as tool


@pytest.fixture()
def cfg_copy(tmp_path) -> Path:
    dst = tmp_path / "config"
    shutil.copytree(config_dir(), dst)
    return dst


def _edit_ros_params(path: Path, **changes) -> None:
    data = yaml.safe_load(path.read_text())
    data["/**"]["ros__parameters"].update(changes)
    path.write_text(yaml.safe_dump(data))


def test_only_and_trajectory_run_just_that(tmp_path, capsys):
    out = tmp_path / "out"
    rc = tool.main(
        [
            "--out",
            str(out),
            "--only",
            "e4",
            "--trajectory",
            "hold_test",
            "--no-gain-limit",
            "--no-figures",
        ]
    )
    text = capsys.readouterr().out
    assert rc == 0, text
    res = json.loads((out / "results.json").read_text())
    assert set(res["cases"]) == {
        "E4_feedback_only",
        "E4_cached",
        "E4_feedback_only_8Hz",
        "E4_feedback_only_12Hz",
    }
    assert list(res["summary"]) == ["E4"]
    assert res["meta"]["only"] == ["E4"] and res["meta"]["trajectory"] == "hold_test"
    # the 2 s path plus the 1 s settle, not the 12 s excavation
    assert res["cases"]["E4_cached"]["duration_s"] == pytest.approx(3.0, abs=0.05)
    cdir = config_dir()
    for f in ("hardware_interface.yaml", "osc_controller.yaml", "plant.yaml", "model.yaml"):
        assert str(cdir / f) in text, f"{f} not reported as used:\n{text}"
    assert str(cdir / "trajectories" / "hold_test.yaml") in text


def test_only_rejects_unknown_experiments(capsys):
    with pytest.raises(SystemExit) as exc:
        tool.main(["--only", "E1,E9"])
    assert exc.value.code == 2
    assert "E9" in capsys.readouterr().err


def test_config_dir_hardware_and_controller_files_are_used(cfg_copy, tmp_path, capsys):
    _edit_ros_params(cfg_copy / "hardware_interface.yaml", velocity_filter_hz=40.0, lockstep=True)
    _edit_ros_params(
        cfg_copy / "osc_controller.yaml",
        natural_frequency_hz=[2.0, 2.5, 3.5],
        damping_ratio=[0.9, 0.9, 0.9],
        rate_hz=250.0,
    )
    lines: list[str] = []
    setup = tool.configured_setup(cfg_copy, "hold_test", say=lines.append)
    assert setup.hardware.velocity_filter_hz == 40.0
    # the file's 0.5 s arming is not applied offline, and that is said
    assert setup.hardware.watchdog_arm_s == 0.0
    assert any("watchdog_arm_s 0.5 s" in s and "not applied" in s for s in lines), lines
    assert setup.live_gains.natural_frequency_hz == (2.0, 2.5, 3.5)
    assert setup.live_gains.damping_ratio == (0.9, 0.9, 0.9)
    assert setup.control_rate_hz == 250.0
    assert any(str(cfg_copy / "hardware_interface.yaml") in s for s in lines), lines
    assert any(str(cfg_copy / "osc_controller.yaml") in s for s in lines), lines
    # and the run uses them: the cases report the file's gains
    out = tmp_path / "out"
    rc = tool.main(
        [
            "--config-dir",
            str(cfg_copy),
            "--out",
            str(out),
            "--only",
            "E4",
            "--trajectory",
            "hold_test",
            "--no-gain-limit",
            "--no-figures",
        ]
    )
    assert rc == 0
    res = json.loads((out / "results.json").read_text())
    assert res["cases"]["E4_cached"]["gains_hz"] == [2.0, 2.5, 3.5]
    assert res["meta"]["gains_hz"] == [2.0, 2.5, 3.5]


def test_config_dir_without_node_files_says_defaults(cfg_copy):
    (cfg_copy / "hardware_interface.yaml").unlink()
    (cfg_copy / "osc_controller.yaml").unlink()
    lines: list[str] = []
    setup = tool.configured_setup(cfg_copy, say=lines.append)
    assert setup.live_gains.natural_frequency_hz == (3.0, 3.0, 3.0)
    assert sum("built-in defaults" in s for s in lines) == 2, lines


def test_bad_hardware_value_names_the_file(cfg_copy, capsys):
    _edit_ros_params(cfg_copy / "hardware_interface.yaml", velocity_filter_hz=-5.0)
    rc = tool.main(["--config-dir", str(cfg_copy), "--only", "E4", "--no-figures"])
    err = capsys.readouterr().err
    assert rc == 1
    assert "hardware_interface.yaml" in err and "velocity_filter_hz" in err


def test_bad_controller_gains_name_the_file(cfg_copy, capsys):
    _edit_ros_params(cfg_copy / "osc_controller.yaml", natural_frequency_hz=[3.0, 3.0])
    rc = tool.main(["--config-dir", str(cfg_copy), "--only", "E4", "--no-figures"])
    err = capsys.readouterr().err
    assert rc == 1
    assert "osc_controller.yaml" in err


def test_unknown_trajectory_lists_the_available_ones(capsys):
    rc = tool.main(["--trajectory", "nope", "--only", "E4", "--no-figures"])
    err = capsys.readouterr().err
    assert rc == 1
    assert "nope" in err and "hold_test" in err and "excavation" in err


def test_missing_config_dir_is_an_error(tmp_path, capsys):
    rc = tool.main(["--config-dir", str(tmp_path / "absent"), "--only", "E4"])
    assert rc == 1
    assert "absent" in capsys.readouterr().err
