"""excavator_analyze (core/analysis.py, tools/analyze.py) and the reference bag. ROS-free.

The expected numbers are computed here from the bag's raw messages, decoded independently
with ``rosbags``' own rosbag2 reader (not our decoder), and compared with what the tool wrote.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from rosbags.rosbag2 import Reader

import bag_readers
from excavator_control.core import analysis
from excavator_control.tools import analyze
from excavator_sim.tools.make_reference_bag import (
    REFERENCE,
    TOPICS,
    SessionSpec,
    record_offline_session,
)

REPO = Path(__file__).resolve().parents[1]
REF_BAG = REPO / "bags" / "reference" / "excavation_cached_4s"


def raw_messages(bag: Path, topic: str) -> list:
    """Messages of one topic, decoded by rosbags from the bag's embedded definitions."""
    out = []
    with Reader(bag) as reader:
        store = bag_readers.rosbags_typestore(reader)
        conns = [c for c in reader.connections if c.topic == topic]
        for c, _t, raw in reader.messages(connections=conns):
            out.append(store.deserialize_cdr(raw, c.msgtype))
    return out


def stamp(m) -> int:
    return m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec


@pytest.fixture(scope="module")
def ref_report(tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("ref_analysis")
    assert analyze.main([str(REF_BAG), "--out", str(out)]) == 0
    return out, json.loads((out / "metrics.json").read_text())


@pytest.fixture(scope="module")
def none_bag(tmp_path_factory) -> Path:
    """The reference session with feedback only (mode none): the other side of a comparison."""
    path = tmp_path_factory.mktemp("bags") / "excavation_none_4s"
    spec = SessionSpec(
        **{
            **REFERENCE.__dict__,
            "mode": "none",
            "topics": ("/osc/tracking", "/osc/status", "/diagnostics", "/joint_states"),
        }
    )
    record_offline_session(path, spec)
    return path


# -- the committed reference bag ---------------------------------------------------------------


def test_reference_bag_is_small_and_says_what_it_is():
    files = list(REF_BAG.iterdir())
    size = sum(f.stat().st_size for f in files)
    assert size < 700 * 1024, f"reference bag is {size / 1024:.0f} KiB"
    meta = yaml.safe_load((REF_BAG / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == "mcap"
    topics = {
        t["topic_metadata"]["name"]: t["topic_metadata"]["type"]
        for t in meta["topics_with_message_count"]
    }
    assert topics == {k: v.type for k, v in TOPICS.items()}
    custom = meta["custom_data"]
    assert custom["excavator_osc.mode"] == REFERENCE.mode
    assert custom["excavator_osc.trajectory"] == REFERENCE.trajectory
    for topic, n in REFERENCE.decimate.items():
        assert f"{topic}={n}" in custom["excavator_osc.decimate"]


def test_reference_topics_are_the_recorders(repo_root):
    cfg = yaml.safe_load((repo_root / "config" / "recorder.yaml").read_text())
    entries = [e.split() for e in cfg["/**"]["ros__parameters"]["topics"]]
    # every recorded topic with its type (subscribed at start-up)
    assert {e[0]: e[1] for e in entries} == {k: v.type for k, v in TOPICS.items()}


def test_offline_bag_is_deterministic(tmp_path):
    spec = SessionSpec(mode="none", hold_s=0.2, duration_s=0.6, decimate={"/clock": 5})
    a = tmp_path / "a" / "s"
    b = tmp_path / "b" / "s"
    record_offline_session(a, spec)
    record_offline_session(b, spec)
    for f in ("s_0.mcap", "metadata.yaml"):
        assert (a / f).read_bytes() == (b / f).read_bytes()


# -- analyze on the reference bag: numbers from the raw messages ---------------------------------


def test_goal_metrics_match_the_raw_messages(ref_report):
    _out, doc = ref_report
    msgs = sorted(raw_messages(REF_BAG, "/osc/tracking"), key=stamp)
    goal = [m for m in msgs if m.mode != "hold"]
    # one goal, the cached excavation, contiguous and cut off by the end of the bag
    assert goal and all(m.mode == "cached" for m in goal)
    first = msgs.index(goal[0])
    assert msgs[first:] == goal
    e = np.array([m.error for m in goal])
    n = np.hypot(e[:, 0], e[:, 1])
    tfs = np.array([m.time_from_start_s for m in goal])
    (g,) = doc["bags"][0]["goals"]
    assert g["mode"] == "cached"
    assert g["ended_by"] == "end of bag" and not g["complete"]
    assert g["samples"] == len(goal)
    assert g["duration_s"] == pytest.approx(tfs[-1] - tfs[0], abs=1e-12)
    assert g["rms_tip_error_m"] == pytest.approx(math.sqrt(np.mean(n**2)), rel=1e-12)
    assert g["max_tip_error_m"] == pytest.approx(n.max(), rel=1e-12)
    assert g["rms_error"] == pytest.approx(np.sqrt(np.mean(e**2, axis=0)).tolist(), rel=1e-12)
    assert g["max_abs_error"] == pytest.approx(np.abs(e).max(axis=0).tolist(), rel=1e-12)
    fb = np.array([m.effort_feedback for m in goal])
    assert g["rms_effort_feedback_nm"] == pytest.approx(
        np.sqrt(np.mean(fb**2, axis=0)).tolist(), rel=1e-12
    )
    # the session itself: cached compensation tracks to a few mm
    assert 0.001 < g["rms_tip_error_m"] < 0.010
    assert g["duration_s"] == pytest.approx(REFERENCE.duration_s - REFERENCE.hold_s, abs=0.01)
    # true tip error (from /sim/true_state) is there and of the same order
    assert 0.5 < g["true_tip"]["rms_tip_error_m"] / g["rms_tip_error_m"] < 2.0


def test_controller_period_matches_the_stamps(ref_report):
    _out, doc = ref_report
    st = np.array(sorted(stamp(m) for m in raw_messages(REF_BAG, "/osc/tracking")), dtype=np.int64)
    status = raw_messages(REF_BAG, "/osc/status")
    nominal = 1.0 / status[-1].rate_hz
    dev = np.abs(np.diff(st) * 1e-9 - nominal)
    p = doc["bags"][0]["controller_period"]["/osc/tracking"]
    assert p["nominal_s"] == pytest.approx(nominal)
    assert p["samples"] == st.size - 1
    assert p["dev_p50_s"] == pytest.approx(np.percentile(dev, 50), abs=1e-12)
    assert p["dev_p99_s"] == pytest.approx(np.percentile(dev, 99), abs=1e-12)
    assert p["dev_max_s"] == pytest.approx(dev.max(), abs=1e-12)
    # lockstep at 500 Hz sensors and 200 Hz control: periods alternate 4 ms / 6 ms
    assert p["dev_max_s"] == pytest.approx(0.001, abs=1e-6)
    # /joint_torque_command is decimated in the reference bag: not timed
    assert "skipped" in doc["bags"][0]["controller_period"]["/joint_torque_command"]
    s = doc["bags"][0]["controller_status"]
    assert s["overruns"] == status[-1].overruns == 0
    assert s["cycles"] == status[-1].cycles


def test_no_events_in_a_clean_session(ref_report):
    _out, doc = ref_report
    levels = {s.level for a in raw_messages(REF_BAG, "/diagnostics") for s in a.status}
    assert levels == {0}
    assert doc["bags"][0]["events"] == []
    assert doc["bags"][0]["watchdog_faults"] == []


def test_report_and_figures(ref_report):
    out, doc = ref_report
    md = (out / "report.md").read_text()
    for f in doc["figures"]["0"]:
        assert (out / f).stat().st_size > 5000
        assert f"]({f})" in md
    assert "RMS tip error (mm)" in md
    g = doc["bags"][0]["goals"][0]
    assert f"{g['rms_tip_error_m'] * 1000:.1f}" in md


# -- two bags ----------------------------------------------------------------------------------


def test_two_bags_side_by_side(tmp_path, none_bag, capsys):
    out = tmp_path / "cmp"
    assert (
        analyze.main(
            [
                str(REF_BAG),
                str(none_bag),
                "--out",
                str(out),
                "--label",
                "cached",
                "--label",
                "feedback-only",
            ]
        )
        == 0
    )
    doc = json.loads((out / "metrics.json").read_text())
    assert [b["label"] for b in doc["bags"]] == ["cached", "feedback-only"]
    raw_none = [m for m in raw_messages(none_bag, "/osc/tracking") if m.mode != "hold"]
    e = np.array([m.error for m in raw_none])
    rms_none = math.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2))
    comp = doc["comparison"][0]
    assert comp["rms_tip_error_m"][1] == pytest.approx(rms_none, rel=1e-12)
    assert comp["rms_ratio_second_over_first"] == pytest.approx(
        rms_none / comp["rms_tip_error_m"][0], rel=1e-12
    )
    # feedback only is several times worse than cached compensation (paper Fig. 10)
    assert comp["rms_ratio_second_over_first"] > 2.5
    md = (out / "report.md").read_text()
    assert "| metric | cached | feedback-only |" in md
    assert "RMS tip error ratio (2nd / 1st)" in md
    assert (out / "goal0_path.png").exists() and (out / "goal0_torque.png").exists()
    assert "report:" in capsys.readouterr().out


# -- faults --------------------------------------------------------------------------------------


def test_watchdog_fault_is_reported(tmp_path):
    bag = tmp_path / "stall"
    spec = SessionSpec(
        mode="none",
        hold_s=0.3,
        duration_s=2.0,
        stall_at_s=0.4,
        stall_for_s=0.15,  # > watchdog_latch_s (0.1 s)
        topics=("/osc/tracking", "/osc/status", "/diagnostics"),
    )
    summary = record_offline_session(bag, spec)
    assert summary["watchdog_trips"] == 1
    out = tmp_path / "out"
    assert analyze.main([str(bag), "--out", str(out), "--no-plots"]) == 0
    doc = json.loads((out / "metrics.json").read_text())
    b = doc["bags"][0]
    (wd,) = b["watchdog_faults"]
    assert wd["name"] == "hardware_interface: watchdog" and wd["previous"] == "OK"
    assert wd["message"].startswith("watchdog: no valid torque command")
    t_stall = spec.hold_s + spec.stall_at_s
    assert t_stall < wd["t_s"] <= t_stall + 0.5 + 1e-6  # diagnostics come at 2 Hz
    # the silent controller leaves a hole in the tracking stamps
    assert b["controller_period"]["/osc/tracking"]["late"] == 1
    assert b["controller_period"]["/osc/tracking"]["dev_max_s"] > 0.04
    assert "watchdog fault latched" in (out / "report.md").read_text()


def test_a_watchdog_hold_is_counted_and_named_not_a_fault(tmp_path):
    """A controller silent for 50 ms (between watchdog_timeout_s and watchdog_latch_s): the
    HI holds neutral and resumes; the analysis counts the hold, no fault."""
    bag = tmp_path / "late"
    spec = SessionSpec(mode="none", hold_s=0.3, duration_s=2.0, stall_at_s=0.4,
                       stall_for_s=0.05, topics=("/osc/tracking", "/osc/status", "/diagnostics"))
    summary = record_offline_session(bag, spec)
    assert summary["watchdog_trips"] == 0 and summary["fault"] == ""
    out = tmp_path / "out"
    assert analyze.main([str(bag), "--out", str(out), "--no-plots"]) == 0
    b = json.loads((out / "metrics.json").read_text())["bags"][0]
    assert b["watchdog_faults"] == [] and b["watchdog_holds"] == 1
    assert "held the spools neutral 1 time(s)" in (out / "report.md").read_text()


def test_diagnostics_counter_over_a_restart():
    from types import SimpleNamespace as NS

    from excavator_control.core.analysis import diagnostics_counter

    def arr(n):
        kv = [NS(key="watchdog_holds", value=str(n))]
        return 0, NS(status=[NS(name="hardware_interface: watchdog", values=kv)])

    assert diagnostics_counter([arr(n) for n in (2, 3, 5, 0, 1)], "hardware_interface: watchdog",
                               "watchdog_holds") == 3 + 1
    assert diagnostics_counter([], "hardware_interface: watchdog", "watchdog_holds") is None


def test_diagnostics_events_transitions():
    class KV:
        def __init__(self, k, v):
            self.key, self.value = k, v

    class S:
        def __init__(self, name, level, msg):
            self.name, self.level, self.message, self.values = name, level, msg, [KV("a", "1")]

    class A:
        def __init__(self, t, statuses):
            self.header = type("H", (), {"stamp": type("T", (), {"sec": t, "nanosec": 0})()})()
            self.status = statuses

    items = [
        (0, A(1, [S("w", 0, "ok"), S("s", 1, "no data yet")])),
        (0, A(2, [S("w", 2, "fault"), S("s", 0, "ok")])),
        (0, A(3, [S("w", 2, "fault")])),
        (0, A(4, [S("w", 0, "ok")])),
    ]
    ev = analysis.diagnostics_events(items, 1_000_000_000)
    assert [(e["t_s"], e["name"], e["previous"], e["level"]) for e in ev] == [
        (0.0, "s", None, "WARN"),
        (1.0, "w", "OK", "ERROR"),
        (1.0, "s", "WARN", "OK"),
        (3.0, "w", "ERROR", "OK"),
    ]


# -- goal splitting -----------------------------------------------------------------------------


def _tracking(modes, tfs) -> analysis.Tracking:
    n = len(modes)
    z = np.zeros((n, 3))
    st = np.arange(n, dtype=np.int64) * 5_000_000
    return analysis.Tracking(
        st,
        st * 1e-9,
        list(modes),
        np.asarray(tfs, float),
        z,
        z,
        z,
        z,
        z,
        z,
        ["boom", "arm", "bucket"],
    )


def test_split_goals_on_hold_reset_and_mode_change():
    modes = [
        "hold",
        "cached",
        "cached",
        "cached",
        "cached",
        "hold",
        "none",
        "none",
        "online",
        "online",
    ]
    tfs = [0, 0.0, 0.005, 0.0, 0.005, 0, 0.0, 0.005, 0.0, 0.005]
    goals = analysis.split_goals(_tracking(modes, tfs))
    assert [(g.start, g.stop, g.mode, g.ended_by) for g in goals] == [
        (1, 3, "cached", "reset"),
        (3, 5, "cached", "hold"),
        (6, 8, "none", "mode change"),
        (8, 10, "online", "end of bag"),
    ]
    assert analysis.split_goals(_tracking(["hold"] * 3, [0, 0, 0])) == []


def test_period_stats():
    st = np.array([0, 5, 10, 16, 20, 35], dtype=np.int64) * 1_000_000
    p = analysis.period_stats(st, 0.005)
    assert p["samples"] == 5 and p["late"] == 1
    assert p["dev_max_s"] == pytest.approx(0.010)
    assert p["dev_p50_s"] == pytest.approx(0.001)
    assert analysis.period_stats(st, None)["nominal_s"] == pytest.approx(0.005)


# -- bad input ----------------------------------------------------------------------------------


def _fails(capsys, argv, *needles):
    assert analyze.main(argv) == 1
    err = capsys.readouterr().err
    for n in needles:
        assert n in err, err
    return err


def test_missing_bag(tmp_path, capsys):
    missing = tmp_path / "nope"
    _fails(capsys, [str(missing), "--out", str(tmp_path / "o")], str(missing), "no such bag")


def test_directory_that_is_not_a_bag(tmp_path, capsys):
    d = tmp_path / "empty_dir"
    d.mkdir()
    (d / "notes.txt").write_text("hello")
    _fails(capsys, [str(d), "--out", str(tmp_path / "o")], str(d), "not a rosbag2 MCAP bag")


def test_file_that_is_not_mcap(tmp_path, capsys):
    d = tmp_path / "fake"
    d.mkdir()
    (d / "fake_0.mcap").write_bytes(b"this is not an mcap file at all, just some bytes" * 4)
    _fails(capsys, [str(d), "--out", str(tmp_path / "o")], str(d))
    f = tmp_path / "plain.mcap"
    f.write_text("nope" * 20)
    _fails(capsys, [str(f), "--out", str(tmp_path / "o")], str(f))


def test_bag_without_tracking(tmp_path, capsys):
    bag = tmp_path / "js_only"
    record_offline_session(
        bag, SessionSpec(mode="none", hold_s=0.1, duration_s=0.2, topics=("/joint_states",))
    )
    _fails(capsys, [str(bag), "--out", str(tmp_path / "o")], str(bag), "/osc/tracking")


def test_second_bag_bad_names_it(tmp_path, capsys):
    missing = tmp_path / "second"
    _fails(capsys, [str(REF_BAG), str(missing), "--out", str(tmp_path / "o")], str(missing))


def test_label_count_must_match(tmp_path, capsys):
    _fails(
        capsys,
        [str(REF_BAG), "--label", "a", "--label", "b", "--out", str(tmp_path / "o")],
        "--label",
    )


def test_commands_faster_than_the_control_rate_are_timed_against_their_own_period(tmp_path):
    # In lockstep the controller answers every joint state (500 Hz) with a torque command.
    out = {}
    for every in (False, True):
        bag = tmp_path / f"cmd_{every}"
        spec = SessionSpec(
            mode="none",
            hold_s=0.2,
            duration_s=0.6,
            command_every_state=every,
            topics=("/osc/tracking", "/osc/status", "/joint_torque_command"),
        )
        record_offline_session(bag, spec)
        doc = analyze.run([str(bag)], tmp_path / f"o_{every}", plots=False)
        out[every] = doc["bags"][0]["controller_period"]
    assert "note" not in out[False]["/joint_torque_command"]
    assert out[False]["/joint_torque_command"]["nominal_s"] == pytest.approx(0.005)
    fast = out[True]["/joint_torque_command"]
    assert "faster than the control rate" in fast["note"]
    assert fast["nominal_s"] == pytest.approx(0.002) and fast["dev_max_s"] < 1e-9
    # the control period itself (tracking) is the same either way
    assert out[True]["/osc/tracking"] == out[False]["/osc/tracking"]


def test_cycle_timing_rebases_only_faster_topics():
    fast = np.arange(0, 100, dtype=np.int64) * 2_000_000  # 500 Hz against a 5 ms period
    f = analysis.cycle_timing(fast, 0.005)
    assert f["nominal_s"] == pytest.approx(0.002) and "note" in f
    slow = np.cumsum(np.r_[0, np.full(50, 29_000_000)]).astype(np.int64)  # an overloaded loop
    sl = analysis.cycle_timing(slow, 0.005)
    assert sl["nominal_s"] == pytest.approx(0.005) and "note" not in sl
    assert sl["late"] == 50 and sl["dev_p50_s"] == pytest.approx(0.024)


# -- goals whose start was not recorded ------------------------------------------------------


def _copy_dropping(src: Path, dst: Path, drop_topics: set[str], until_ns: int) -> None:
    """``src`` rewritten to ``dst`` without the messages of ``drop_topics`` before ``until_ns``
    (as if the recorder had subscribed to them late)."""
    from excavator_control.core.bagfile import BagReader, BagWriter

    reader = BagReader(src)
    with BagWriter(dst, custom_data=reader.metadata.get("custom_data")) as w:
        cids = {name: w.add_topic(info) for name, info in reader.topics.items()}
        for m in reader.messages():
            if m.topic in drop_topics and m.timestamp_ns < until_ns:
                continue
            w.write(cids[m.topic], m.timestamp_ns, m.data)


def test_goal_start_recorded_in_the_reference_bag():
    a = analysis.analyze_bag(REF_BAG)
    (g,) = a.metrics["goals"]
    assert g["start_recorded"], g["start"]
    assert g["start"]["first_tracking_offset_s"] < 0.02
    # the goal's goal_info.stamp and its first tracking sample's header.stamp: one clock
    assert 0.0 <= g["start"]["first_tracking_stamp_offset_s"] < 0.02
    assert not analyze.start_problem(g)


@pytest.mark.parametrize(
    "late",
    [
        {analysis.TRACKING, analysis.ACTION_FEEDBACK},
        {analysis.ACTION_STATUS},
    ],
    ids=["tracking+feedback", "status"],
)
def test_goal_whose_start_was_not_recorded_is_flagged(tmp_path, late):
    """The measured failure: tracking, feedback (and status) recorded from 1.06 s after the
    goal was accepted. The analysis must say so instead of calling the rest the goal."""
    ref = analysis.analyze_bag(REF_BAG).metrics["goals"][0]["start"]
    accepted = ref["accepted_log_ns"]
    bag = tmp_path / "late"
    _copy_dropping(REF_BAG, bag, late, accepted + 1_060_000_000)
    a = analysis.analyze_bag(bag)
    (g,) = a.metrics["goals"]
    assert not g["start_recorded"] and not g["complete"]
    assert set(g["start"]["missing"]) >= late, g["start"]
    assert "PARTIAL GOAL" in analyze.start_problem(g)
    if analysis.TRACKING in late:
        assert g["start"]["time_from_start_first_s"] > 1.0
    report = analyze.report_markdown([a], {})
    assert "PARTIAL GOAL" in report
