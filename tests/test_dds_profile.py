"""config/fastdds.xml: the graph's Fast DDS profile (discovery timing at start-up).

What it may change (discovery announcements only: no transports, no QoS), who sets it
(scripts/env.sh, excavator_control.core.paths.dds_profile_defaults: never over a file the user
set), and that this Fast DDS reads it from FASTDDS_DEFAULT_PROFILES_FILE without an error. Its
effect is a figure: bench/bench_discovery.py.
"""

from __future__ import annotations

import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

from excavator_control.core.paths import DDS_PROFILE_VARS, dds_profile_defaults

#: processes here create one participant each with discovery OFF: no graph, no DDS domain
#: shared with another test (tests/conftest.py would otherwise run this module with the nodes)
STARTS_NODES = False

ROOT = Path(__file__).resolve().parents[1]
PROFILE = ROOT / "config" / "fastdds.xml"
NS = "{http://www.eprosima.com}"


def _participant() -> ET.Element:
    root = ET.parse(PROFILE).getroot()
    found = root.findall(f"./{NS}profiles/{NS}participant")
    assert len(found) == 1, "one participant profile"
    return found[0]


def test_profile_is_the_default_participant_profile_and_changes_discovery_only() -> None:
    p = _participant()
    assert p.get("is_default_profile") == "true"
    root = ET.parse(PROFILE).getroot()
    # nothing but the participant profile: no transports, no data writer / reader QoS
    assert [c.tag for c in root.iter() if c.tag.endswith(("transport_descriptors", "data_writer",
                                                         "data_reader", "topic"))] == []
    rtps = p.find(f"{NS}rtps")
    assert rtps is not None and [c.tag for c in rtps] == [f"{NS}builtin"]
    builtin = rtps.find(f"{NS}builtin")
    assert builtin is not None and [c.tag for c in builtin] == [f"{NS}discovery_config"]
    ann = builtin.find(f"{NS}discovery_config/{NS}initialAnnouncements")
    assert ann is not None
    count = int(ann.findtext(f"{NS}count", "0"))
    period_s = (int(ann.findtext(f"{NS}period/{NS}sec", "0"))
                + int(ann.findtext(f"{NS}period/{NS}nanosec", "0")) * 1e-9)
    # announcing over the first ~3 s (Fast DDS's periodic announcement period) at 100 ms
    assert count * period_s >= 2.5 and 0 < period_s <= 0.2, (count, period_s)


def test_defaults_set_the_profile_only_when_no_profiles_file_is_set() -> None:
    env: dict[str, str] = {}
    dds_profile_defaults(env)
    assert env == {"FASTDDS_DEFAULT_PROFILES_FILE": str(PROFILE)}
    for var in DDS_PROFILE_VARS:
        env = {var: "/users/own.xml"}
        dds_profile_defaults(env)
        assert env == {var: "/users/own.xml"}, var


def _env_without_profile(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in DDS_PROFILE_VARS}
    env.update(extra)
    return env


def _env_sh(**preset: str) -> str:
    env = _env_without_profile(**preset)
    proc = subprocess.run(
        ["bash", "-c", 'source scripts/env.sh && printf "%s" "${FASTDDS_DEFAULT_PROFILES_FILE:-}"'],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=30,
    )
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def test_env_sh_exports_the_profile_unless_one_is_set() -> None:
    assert _env_sh() == str(PROFILE)
    assert _env_sh(FASTDDS_DEFAULT_PROFILES_FILE="/users/own.xml") == "/users/own.xml"
    assert _env_sh(FASTRTPS_DEFAULT_PROFILES_FILE="/users/own.xml") == ""


def _participant_stderr(profile: Path) -> str:
    """stderr of a process that creates one participant (discovery off) with ``profile``."""
    env = _env_without_profile(FASTDDS_DEFAULT_PROFILES_FILE=str(profile),
                               ROS_AUTOMATIC_DISCOVERY_RANGE="OFF")
    code = ("import rclpy\nrclpy.init()\nn = rclpy.create_node('dds_profile_check')\n"
            "n.destroy_node()\nrclpy.shutdown()\nprint('participant ok')\n")
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                          text=True, timeout=60, stdin=subprocess.DEVNULL)
    assert proc.returncode == 0 and "participant ok" in proc.stdout, proc.stdout + proc.stderr
    return proc.stderr


def test_fast_dds_reads_the_variable_and_the_profile_without_error(tmp_path: Path) -> None:
    # this Fast DDS reads FASTDDS_DEFAULT_PROFILES_FILE: a broken file is reported, naming it
    broken = tmp_path / "broken.xml"
    broken.write_text(PROFILE.read_text()[:200])
    err = _participant_stderr(broken)
    assert "XMLPARSER" in err and str(broken) in err, err
    # ... and ours loads without a word
    err = _participant_stderr(PROFILE)
    assert "XMLPARSER" not in err and "Error" not in err, err
