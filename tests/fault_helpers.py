"""Helpers of the fault tests from outside (tests/test_faults.py) and their benchmark
(bench/bench_faults.py): kill, freeze and starve nodes of a running graph, and measure from the
nodes' own stamps when the valves went neutral.

Stamps used (all nodes stamp with the same system clock in real time; in lockstep with sim
time):

- the HI's receipt of the last torque command: its ``hardware_interface: watchdog`` status
  (array stamp - ``command_age_s``, both the HI's clock);
- the HI's first neutral ``/valve/command`` (its ``header.stamp``);
- valve_sim's applied spool: ``valve_sim: driver`` ``applied_neutral_since_s`` (the start of
  the step from which it integrates a neutral spool, its stamps), ``last_neutral_after_command_s``
  (that minus its receipt of the last valid command) and ``last_neutral_by_timeout``;
- the physical spool and the arm: ``/sim/true_state`` (valve_sim's stamps).
"""

from __future__ import annotations

import math
import re
import signal
from dataclasses import dataclass, field

import numpy as np

from ros_helpers import RosProbe, stamp_ns
from test_graph import Watch
from test_osc_controller_node import diag_values

#: machine.yaml joint_velocity_limit_rad_s (boom, arm, bucket)
SPEED_LIMIT = np.array([1.4, 1.85, 4.7])
MAX_TIP_MOTION_M = 0.02


def _has(arr, name: str) -> bool:
    return any(st.name == name for st in arr.status)


def newest_diag(w: Watch, name: str, after_ns: int = 0):
    """(array stamp ns, values) of the newest /diagnostics status ``name`` stamped after
    ``after_ns``, or None. (A status name comes from one node, whose stamps increase: the
    scan from the newest array stops at the first one of that name stamped before.)"""
    for arr in reversed(list(w.diags)):
        if not _has(arr, name):
            continue
        if stamp_ns(arr.header.stamp) <= after_ns:
            return None
        return stamp_ns(arr.header.stamp), diag_values(arr, name)
    return None


def wait_diag(w: Watch, name: str, cond, timeout: float, after_ns: int = 0):
    """Spin until a status ``name`` stamped after ``after_ns`` satisfies ``cond(values)``;
    (stamp ns, values) or None. Each array is looked at once (a probe that re-scanned its
    whole diagnostics log after every callback would fall behind the nodes)."""
    found: list = []
    seen = [w.diags.received - len(w.diags)]  # arrays received before those looked at

    def check() -> bool:
        new = w.diags.since(seen[0])
        seen[0] = w.diags.received
        for arr in new:
            if not _has(arr, name) or stamp_ns(arr.header.stamp) <= after_ns:
                continue
            d = diag_values(arr, name)
            if cond(d):
                found.append((stamp_ns(arr.header.stamp), d))
                return True
        return False

    w.probe.spin_until(check, timeout)
    return found[0] if found else None


def sim_moving(d: dict) -> bool:
    """valve_sim's applied spool is open (a ``valve_sim: driver`` status)."""
    return d.get("applied_neutral_since_s") == "-1"


def armed(w: Watch, after_ns: int) -> bool:
    """The HI is un-faulted with fresh torque commands and valve_sim's applied spool is open,
    both by statuses stamped after ``after_ns`` (the nodes' own records: the probe's copy of
    the 500 Hz command stream lags behind the nodes on a loaded machine)."""
    hi = newest_diag(w, "hardware_interface: watchdog", after_ns)
    sim = newest_diag(w, "valve_sim: driver", after_ns)
    return (hi is not None and hi[1]["_level"] == 0 and float(hi[1]["command_age_s"]) >= 0
            and sim is not None and sim_moving(sim[1]))


def sim_neutral_throughout(w: Watch, since_ns: int, until_ns: int,
                           timeout: float = 10.0) -> tuple[bool, dict | None]:
    """valve_sim's applied spool was neutral from before ``since_ns`` to at least
    ``until_ns`` (a driver status stamped after ``until_ns`` whose neutral stretch began
    before ``since_ns``): (that, the status)."""
    r = wait_diag(w, "valve_sim: driver", lambda d: True, timeout, after_ns=until_ns)
    if r is None:
        return False, None
    d = r[1]
    return (not sim_moving(d) and float(d["applied_neutral_since_s"]) * 1e9 <= since_ns), d


def hi_fault(w: Watch, after_ns: int = 0) -> str:
    """The newest latched HI fault ('' when none) from statuses stamped after ``after_ns``."""
    r = newest_diag(w, "hardware_interface: watchdog", after_ns)
    return r[1]["_message"] if r is not None and r[1]["_level"] == 2 else ""


@dataclass
class Motion:
    """Ground truth over a window: the largest tip displacement from the first sample (m),
    the largest joint speeds (rad/s), and the sample count."""

    tip_m: float
    speed: np.ndarray
    n: int
    span_s: float

    @property
    def overspeed(self) -> bool:
        return bool(np.any(self.speed > SPEED_LIMIT))

    def __str__(self) -> str:
        return (f"tip moved {self.tip_m * 1e3:.1f} mm, fastest joints "
                f"{np.round(self.speed, 2).tolist()} rad/s (limits {SPEED_LIMIT.tolist()}), "
                f"{self.n} samples over {self.span_s:.2f} s")


def motion(states) -> Motion:
    states = list(states)
    if not states:
        return Motion(math.nan, np.full(3, math.nan), 0, 0.0)
    tips = np.array([s.tip_pose[:2] for s in states])
    vel = np.abs(np.array([s.velocity_rad_s for s in states]))
    return Motion(float(np.max(np.hypot(*(tips - tips[0]).T))), vel.max(axis=0), len(states),
                  (stamp_ns(states[-1]) - stamp_ns(states[0])) * 1e-9)


def physical_neutral_ns(w: Watch, after_ns: int, tol: float = 0.01,
                        until_ns: int | None = None) -> int | None:
    """Stamp of the first /sim/true_state after ``after_ns`` with every physical spool within
    ``tol`` of neutral and staying so (up to ``until_ns`` if given), or None."""
    st = [s for s in list(w.true) if stamp_ns(s) > after_ns
          and (until_ns is None or stamp_ns(s) <= until_ns)]
    ok = [bool(np.all(np.abs(s.spool) < tol)) for s in st]
    for i in range(len(st)):
        if all(ok[i:]):
            return stamp_ns(st[i]) if i < len(st) else None
    return None


@dataclass
class KillFigures:
    """One kill episode, s (NaN where not measured)."""

    node: str
    hi_neutral_after_cmd_s: float = math.nan   # HI: first neutral valve cmd - its last cmd rx
    sim_neutral_after_cmd_s: float = math.nan  # sim applied neutral - its last valve cmd rx
    #: the end of valve_sim's last step integrated with an open spool - its last valve cmd rx
    #: (the plant-side figure: = the above unless valve_sim's thread stalled across the
    #: timeout, e.g. a publish blocked by the dead peer: steps it then skips are not
    #: integrated at all)
    sim_open_after_cmd_s: float = math.nan
    sim_neutral_after_torque_s: float = math.nan  # sim applied neutral - HI's last torque rx
    physical_after_s: float = math.nan         # true spool < 0.01 - (HI's / sim's) last rx
    by_timeout: bool = False
    fault: str = ""
    tip_m: float = math.nan
    spool_at_kill: float = math.nan  # largest physical |spool| within 20 ms of the kill
    notes: list[str] = field(default_factory=list)


def controller_kill_figures(w: Watch, t_kill_ns: int, fig: KillFigures,
                            timeout: float = 30.0, stays_s: float = 0.3) -> KillFigures:
    """After a SIGKILL of the controller: the HI's watchdog fault (its neutral output comes
    from the same check) and valve_sim's applied neutral, all from their own stamps; a note
    if valve_sim's applied spool reopened within ``stays_s`` (its clock) of the neutral."""
    r = wait_diag(w, "hardware_interface: watchdog", lambda d: d["_level"] == 2, timeout,
                  after_ns=t_kill_ns)
    assert r is not None, "no watchdog fault reported after the controller's SIGKILL"
    t_rep, d = r
    fig.fault = d["_message"]
    t_rx = t_rep - int(float(d["command_age_s"]) * 1e9)  # HI's receipt of the last command
    if t_rx < t_kill_ns - 200_000_000:
        fig.notes.append(f"latched before the kill: the HI's last torque command came "
                         f"{(t_kill_ns - t_rx) * 1e-6:.0f} ms before it")
    sim = wait_diag(w, "valve_sim: driver",
                    lambda d: not sim_moving(d) and float(d["applied_neutral_since_s"]) * 1e9
                    > t_rx - 1e6, 10.0, after_ns=t_rep)
    # the HI's own figure: its neutral output (the hold) and the fault come from its watchdog
    # check, whose message names the command's age at each on the HI's clock
    m = re.search(r"no valid torque command for [0-9.]+ s \(neutral after ([0-9.]+) s", fig.fault)
    if m:
        fig.hi_neutral_after_cmd_s = float(m.group(1))
    if sim is not None:
        # no reopening after the neutral: valve_sim's neutral stretch later is the same one
        t_n = sim[1]["applied_neutral_since_s"]
        later = wait_diag(w, "valve_sim: driver", lambda d: True, timeout,
                          after_ns=int(float(t_n) * 1e9 + stays_s * 1e9))
        if later is None or later[1]["applied_neutral_since_s"] != t_n:
            fig.notes.append(f"valve_sim's applied spool reopened within {stays_s:g} s of the "
                             f"neutral: {later[1] if later else 'no status'}")
        t_sim = float(sim[1]["applied_neutral_since_s"])
        fig.sim_neutral_after_torque_s = t_sim - t_rx * 1e-9
        fig.sim_neutral_after_cmd_s = float(sim[1]["last_neutral_after_command_s"])
        fig.by_timeout = sim[1]["last_neutral_by_timeout"].lower() == "true"
    t_phys = physical_neutral_ns(w, t_rx)
    if t_phys is not None:
        fig.physical_after_s = (t_phys - t_rx) * 1e-9
    return fig


def hi_kill_figures(w: Watch, t_kill_ns: int, fig: KillFigures,
                    timeout: float = 10.0) -> KillFigures:
    """After a SIGKILL of the HI (at ``t_kill_ns``, system clock): valve_sim's command
    timeout, from its own stamps. ``fig.by_timeout`` False: the valves were already neutral
    (the HI had latched a fault just before its kill), not a timeout episode."""
    sim = wait_diag(w, "valve_sim: driver", lambda d: not sim_moving(d), timeout,
                    after_ns=t_kill_ns + 100_000_000)
    assert sim is not None, (
        "valve_sim's applied spool not neutral after the HI's SIGKILL: newest driver status "
        f"{newest_diag(w, 'valve_sim: driver')}")
    d = sim[1]
    fig.sim_neutral_after_cmd_s = float(d["last_neutral_after_command_s"])
    fig.by_timeout = d["last_neutral_by_timeout"].lower() == "true"
    t_sim = float(d["applied_neutral_since_s"])
    if t_sim * 1e9 < t_kill_ns - 5_000_000:
        fig.by_timeout = False
        fig.notes.append(f"neutral since {(t_kill_ns - t_sim * 1e9) * 1e-6:.0f} ms before the "
                         "kill")
    t_rx = int((t_sim - fig.sim_neutral_after_cmd_s) * 1e9)
    if d.get("applied_open_until_s", "-1") != "-1":
        fig.sim_open_after_cmd_s = float(d["applied_open_until_s"]) - t_rx * 1e-9
        stall = t_sim - float(d["applied_open_until_s"])
        if stall > 0.0021:  # more than a step between the last open step and the neutral one
            fig.notes.append(f"valve_sim did not integrate for {stall * 1e3:.0f} ms across the "
                             "timeout (its thread stalled)")
    t_phys = physical_neutral_ns(w, t_rx)
    if t_phys is not None:
        fig.physical_after_s = (t_phys - t_rx) * 1e-9
    return fig


def hi_kill_motion(w: Watch, n_true: int, t_kill_ns: int, fig: KillFigures,
                   window_s: float = 0.5, timeout: float = 10.0) -> tuple[KillFigures, Motion]:
    """Ground truth (valve_sim's stamps) over ``window_s`` from the kill: the tip's motion
    (into ``fig.tip_m``) and the physical spool's neutral (``fig.physical_after_s``, from
    valve_sim's receipt of the last command). ``n_true``: ``w.true.received`` at the kill
    (the probe's copies lag: they are selected by stamp)."""
    t_end = t_kill_ns + int(window_s * 1e9)
    w.probe.spin_until(lambda: w.true.last is not None and stamp_ns(w.true.last) > t_end,
                       timeout)
    states = [s for s in w.true.since(max(0, n_true - 200))
              if t_kill_ns <= stamp_ns(s) <= t_end]
    m = motion(states)
    fig.tip_m = m.tip_m
    fig.spool_at_kill = max((max(abs(x) for x in s.spool) for s in states
                             if stamp_ns(s) <= t_kill_ns + 20_000_000), default=math.nan)
    if math.isfinite(fig.sim_neutral_after_cmd_s) and fig.by_timeout:
        t_rx = t_kill_ns  # fallback
        sim = newest_diag(w, "valve_sim: driver", t_kill_ns)
        if sim is not None and not sim_moving(sim[1]):
            t_rx = int((float(sim[1]["applied_neutral_since_s"])
                        - fig.sim_neutral_after_cmd_s) * 1e9)
        t_phys = physical_neutral_ns(w, t_rx, until_ns=t_end)
        if t_phys is not None:
            fig.physical_after_s = (t_phys - t_rx) * 1e-9
    return fig, m


def kill(proc) -> None:
    """SIGKILL a NodeProcess by PID and reap it."""
    proc.send_signal(signal.SIGKILL)
    assert proc.wait(10.0) is not None, f"{proc.name} did not die"


def percentiles(xs) -> str:
    a = np.array([x for x in xs if math.isfinite(x)])
    if not len(a):
        return "n/a"
    return (f"p50 {np.percentile(a, 50) * 1e3:.1f} / p99 {np.percentile(a, 99) * 1e3:.1f} / "
            f"max {a.max() * 1e3:.1f} ms (n={len(a)})")


def reset_if_latched(probe: RosProbe, diags) -> tuple[str, bool]:
    """Reset the HI once if its watchdog is latched in the newest of the last 10 /diagnostics
    arrays of ``diags`` (a MessageLog), as an operator does before a goal after a stall of the
    machine latched it, then spin 1 s (the HI re-arms after ``watchdog_arm_s`` of commands).
    Returns (the latched fault's message, the reset succeeded); ("", True) when none was
    latched."""
    from std_srvs.srv import Trigger

    wd = [d for arr in list(diags)[-10:]
          if (d := diag_values(arr, "hardware_interface: watchdog")) is not None]
    if not wd or wd[-1]["_level"] != 2:
        return "", True
    r = probe.call_service(Trigger, "/hardware_interface/reset", Trigger.Request())
    probe.spin_for(1.0)
    return str(wd[-1]["_message"]), r is not None and bool(r.success)


def reset_hi(probe: RosProbe, timeout: float = 30.0) -> str:
    """Call ``/hardware_interface/reset`` through one client per probe, kept for the probe's
    life: a client created per call is matched by a HI started shortly before only after a
    discovery round, and a request sent before that is lost (the call then times out; seen
    after a restart of the HI), while ``service_is_ready`` is already true from the killed
    HI's lingering server entry."""
    import time

    from std_srvs.srv import Trigger

    client = getattr(probe, "_reset_client", None)
    if client is None:
        client = probe._reset_client = probe.node.create_client(
            Trigger, "/hardware_interface/reset")
    assert probe.spin_until(client.service_is_ready, timeout), "no reset service"
    t0 = time.monotonic()
    future = client.call_async(Trigger.Request())
    probe.spin_until(future.done, timeout)
    res = future.result() if future.done() else None
    assert res is not None and res.success, (
        f"reset: {res} after {time.monotonic() - t0:.1f} s")
    return res.message
