"""excavator_main_job: the whole graph on the simulator, one trajectory with cached compensation
and once with feedback only, both recorded, analysed, summarised (the README's main job).

    excavator_main_job [--trajectory excavation] [--realtime] [--out out/main_job] [--jobs 2]
                       [--launch-arg NAME:=VALUE ...]

Steps: (1) cache the trajectory if the table osc_controller would look up is missing
(compensation_cacher); (2) for each mode, launch the graph with the recorder
(excavator_launch, session ``<stamp>_<trajectory>_<mode>``; lockstep unless ``--realtime``, so
the result does not depend on the machine's load), send the goal (excavator_goal
``--wait-recorder``: once the recorder reports its topics as recording),
stop the graph with SIGINT; (3) excavator_analyze on both bags; (4) print a summary with the
bag and report paths. Exit code 0 only if both goals succeeded and the analysis ran.

In lockstep the two sessions run side by side (``--jobs 2``, the default): each graph is
deterministic in sim time whatever the machine does meanwhile, and one lockstep graph keeps
about one core busy. Each then has its own ROS domain (the first session's id and the next
one). In real time (``--realtime``) they run one after the other: two real-time graphs must
not share the CPU.

Runs on ROS_DOMAIN_ID from the environment, or a random private one (60-98) if unset, with
localhost-only discovery unless ROS_AUTOMATIC_DISCOVERY_RANGE is set, and the graph's Fast DDS
profile (config/fastdds.xml: discovery at start-up) unless a profiles file is set.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from excavator_control.core.cacher import CacheSpec, controller_description
from excavator_control.core.errors import ExcavatorError
from excavator_control.core.model import load_model_params
from excavator_control.core.params_file import load_params_files
from excavator_control.core.paths import config_dir, dds_profile_defaults, resolve_config_path
from excavator_control.core.table import TableLibrary, dict_hash
from excavator_control.core.trajectory import load_trajectory

_SAY_LOCK = threading.Lock()


def _say(msg: str) -> None:
    """One line (whole: the two sessions' threads print at the same time)."""
    with _SAY_LOCK:
        sys.stdout.write(f"[main_job] {msg}\n")
        sys.stdout.flush()


def _controller_params() -> dict:
    """osc_controller.yaml's parameters, read strictly (core.config: the one loader)."""
    files = [config_dir() / "osc_controller.yaml"]
    return {k: v for k, (v, _) in load_params_files(files, "/osc_controller").items()}


def _cache_spec(p: dict) -> CacheSpec:
    """The simulated controller osc_controller looks up: its cache_* keys and its elbow."""
    return CacheSpec.from_settings(p, prefix="cache_", elbow=p.get("elbow"))


def cacher_overrides() -> list[str]:
    """``-p`` arguments making compensation_cacher simulate exactly that controller."""
    out = []
    for k, v in _cache_spec(_controller_params()).settings().items():
        out += ["-p", f"{k}:={str(v).lower() if isinstance(v, bool) else v}"]
    return out


def table_present(trajectory: str, table_dir: Path) -> bool:
    """Is the table osc_controller would look up for ``trajectory`` in ``table_dir``?"""
    p = _controller_params()
    model, arm = load_model_params(resolve_config_path(p["model_file"], key="model_file"))
    spec = _cache_spec(p)
    traj = load_trajectory(config_dir() / "trajectories" / f"{trajectory}.yaml")
    try:
        TableLibrary(table_dir).find(
            traj.content_hash,
            dict_hash(model.identity(arm)),
            dict_hash(controller_description(spec, model)),
        )
        return True
    except ValueError:
        return False


def _env() -> dict:
    env = dict(os.environ)
    env.pop("_ROS_WHEELS_BOOTSTRAP_COMPLETE", None)
    env.setdefault("ROS_DOMAIN_ID", str(random.Random().randint(60, 98)))
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    dds_profile_defaults(env)
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _stop(proc: subprocess.Popen, timeout: float = 30.0) -> int:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            return proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            return proc.wait()
    return proc.returncode


def run_session(
    trajectory: str,
    mode: str,
    session: str,
    lockstep: bool,
    table_dir: Path,
    log_dir: Path,
    env: dict,
    timeout_s: float,
    launch_args: tuple[str, ...] = (),
) -> dict:
    """Launch the graph (recording), run one goal, stop. Returns the goal result dict."""
    log_dir.mkdir(parents=True, exist_ok=True)
    launch_log = open(log_dir / f"{session}.launch.log", "w")
    cmd = [
        "excavator_launch",
        f"session:={session}",
        f"lockstep:={'true' if lockstep else 'false'}",
        f"table_dir:={table_dir.resolve()}",
        *launch_args,
    ]
    launch = subprocess.Popen(
        cmd, stdout=launch_log, stderr=subprocess.STDOUT, env=env, start_new_session=True
    )
    try:
        # --wait-recorder: the goal starts only once the recorder records its topics
        goal = [
            "excavator_goal",
            trajectory,
            "--mode",
            mode,
            "--json",
            "--timeout",
            str(timeout_s),
            "--wait-recorder",
            "--recorder-timeout",
            "60",
        ]
        r = subprocess.run(goal, capture_output=True, text=True, env=env, timeout=timeout_s + 60)
        (log_dir / f"{session}.goal.log").write_text(r.stdout + r.stderr)
        result = None
        for line in reversed(r.stdout.strip().splitlines()):
            try:
                last = json.loads(line)
            except json.JSONDecodeError:
                continue
            if last.get("status") == "succeeded" and last.get("result"):
                result = last["result"]
            break
        if launch.poll() is not None:
            raise RuntimeError(
                f"the graph stopped during the goal (exit {launch.returncode}); "
                f"see {launch_log.name}"
            )
        if r.returncode != 0 or result is None:
            raise RuntimeError(
                f"goal '{trajectory}' ({mode}) failed: {(r.stderr or r.stdout).strip()[-500:]}"
            )
        return result
    finally:
        rc = _stop(launch)
        launch_log.close()
        if rc not in (0, None):
            _say(
                f"warning: the launcher exited with {rc} "
                f"(see {log_dir / (session + '.launch.log')})"
            )


def main(argv: list[str] | None = None) -> int:
    """Run the job; a bad config file is one line and exit 1 (no traceback)."""
    try:
        return _main(argv)
    except ExcavatorError as exc:
        _say(f"error: {exc}")
        return 1


def _main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="excavator_main_job", description=__doc__.split("\n\n")[0])
    ap.add_argument("--trajectory", default="excavation")
    clock_mode = ap.add_mutually_exclusive_group()
    clock_mode.add_argument(
        "--realtime",
        action="store_true",
        help="run the graph in real time (like the machine) instead of lockstep; on a loaded "
        "2-core machine real-time Python stalls can trip the watchdog and abort a goal",
    )
    clock_mode.add_argument("--lockstep", action="store_true", help="lockstep (the default)")
    ap.add_argument("--out", default="out/main_job")
    ap.add_argument("--table-dir", default="tables")
    ap.add_argument("--timeout", type=float, default=600.0,
                    help="per goal, s (default 600: lockstep runs as fast as the machine can)")
    ap.add_argument("--jobs", type=int, choices=(1, 2), default=2,
                    help="lockstep: run the two sessions side by side (2, default) or one after "
                    "the other (1); real time always runs them one after the other")
    ap.add_argument("--launch-arg", action="append", default=[], metavar="NAME:=VALUE",
                    help="a further excavator_launch argument for both sessions (repeatable), "
                    "e.g. thread_priority:=0")
    a = ap.parse_args(argv)
    a.lockstep = not a.realtime
    for arg in a.launch_arg:
        name, sep, _ = arg.partition(":=")
        if not sep or not name or name in ("session", "lockstep", "table_dir"):
            ap.error(f"--launch-arg {arg!r}: expected NAME:=VALUE, NAME not session, lockstep "
                     "or table_dir (the main job sets those)")
    t0 = time.perf_counter()
    stamp = time.strftime("%Y%m%d-%H%M%S")
    out = Path(a.out) / stamp
    env = _env()
    table_dir = Path(a.table_dir)
    if table_present(a.trajectory, table_dir):
        _say(f"feedforward table for '{a.trajectory}' found in {table_dir}/")
    else:
        _say(f"no table for '{a.trajectory}' in {table_dir}/: caching it")
        r = subprocess.run(
            [
                "compensation_cacher",
                "--ros-args",
                "-p",
                f"trajectories:=[{a.trajectory}]",
                "-p",
                f"table_dir:={table_dir}",
                *cacher_overrides(),
            ],
            env=env,
        )
        if r.returncode != 0:
            _say("compensation_cacher failed")
            return 1
    results, bags = {}, {}
    runs = (("cached", "cached"), ("none", "feedback-only"))
    clock = "lockstep" if a.lockstep else "real time"
    base_domain = int(env["ROS_DOMAIN_ID"])
    side_by_side = a.lockstep and a.jobs == 2 and base_domain < 232  # (ids 0-232)
    errors: dict[str, str] = {}

    def one(i: int, mode: str, label: str) -> None:
        session = f"{stamp}_{a.trajectory}_{label}"
        s_env = dict(env, ROS_DOMAIN_ID=str(base_domain + i)) if side_by_side else env
        _say(f"{label}: launching the graph ({clock}, ROS_DOMAIN_ID {s_env['ROS_DOMAIN_ID']}), "
             f"recording bags/{session}/")
        try:
            results[label] = run_session(
                a.trajectory, mode, session, a.lockstep, table_dir, out / "logs", s_env,
                a.timeout, tuple(a.launch_arg),
            )
        except (RuntimeError, subprocess.TimeoutExpired) as exc:
            errors[label] = str(exc)
            return
        bags[label] = Path("bags") / session
        rms_mm = results[label].get("rms_tip_error_m", float("nan")) * 1000
        _say(f"{label}: RMS tip error {rms_mm:.1f} mm")

    if side_by_side:
        threads = [threading.Thread(target=one, args=(i, m, lab), name=lab)
                   for i, (m, lab) in enumerate(runs)]
        for th in threads:
            th.start()
        for th in threads:
            th.join()
    else:
        for i, (m, lab) in enumerate(runs):
            one(i, m, lab)
            if errors:
                break
    if errors:
        for label, text in errors.items():
            _say(f"{label}: {text}")
        return 1
    report = out / "report"
    ra = subprocess.run(
        [
            "excavator_analyze",
            str(bags["cached"]),
            str(bags["feedback-only"]),
            "--out",
            str(report),
            "--label",
            "cached",
            "--label",
            "feedback-only",
        ],
        capture_output=True,
        text=True,
        env=env,
    )
    if ra.returncode != 0:
        _say(f"excavator_analyze failed: {ra.stderr.strip()[-800:]}")
        return 1
    # every goal's start must be in its bag (the recorder recorded before the goal began)
    starts = []
    partial = []
    try:
        doc = json.loads((report / "metrics.json").read_text())
    except (OSError, ValueError) as exc:
        _say(f"cannot read {report / 'metrics.json'}: {exc}")
        return 1
    for b in doc.get("bags", []):
        for g in b.get("goals", []):
            st = g.get("start") or {}
            starts.append((b.get("label"), g.get("index"), st))
            if st.get("missing"):
                partial.append(f"{b.get('label')} goal {g.get('index')}: {st['missing']}")
    for label, idx, st in starts:
        offs = ", ".join(
            f"{k.removeprefix('first_').removesuffix('_offset_s')} {v * 1000:+.1f} ms"
            for k, v in st.items()
            if k.endswith("_offset_s") and v is not None
        )
        _say(f"{label} goal {idx}: first recorded samples after acceptance: {offs or 'n/a'}")
    if partial:
        _say("goal start not recorded: " + "; ".join(partial))
        return 1
    c, f = results["cached"], results["feedback-only"]

    def _row(name: str, r: dict) -> str:
        rms, mx = r["rms_tip_error_m"] * 1000, r["max_tip_error_m"] * 1000
        return f"  {name:16s} {rms:11.1f} mm {mx:11.1f} mm"

    lines = [
        "",
        f"Main job: '{a.trajectory}' on the simulator ({clock}), "
        f"{time.perf_counter() - t0:.0f} s",
        f"  {'':16s} {'RMS tip error':>14s} {'max tip error':>14s}",
        _row("cached", c),
        _row("feedback only", f),
        f"  cached / feedback only: {c['rms_tip_error_m'] / f['rms_tip_error_m']:.2f}",
        f"  bags:   {bags['cached']}/  {bags['feedback-only']}/",
        f"  report: {report / 'report.md'}",
    ]
    summary = "\n".join(lines)
    print(summary)
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.txt").write_text(summary + "\n")
    (out / "results.json").write_text(
        json.dumps(
            {
                "results": results,
                "bags": {k: str(v) for k, v in bags.items()},
                "report": str(report / "report.md"),
            },
            indent=2,
        )
        + "\n"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
