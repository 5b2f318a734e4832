"""Compiled (numba) sub-step loop of :meth:`plant.Plant.step`.

Same equations, same order of operations as the reference Python loop
(:meth:`plant.Plant._step_reference`); the rigid body is the closed form of
:mod:`excavator_control.core.fastdyn` instead of pinocchio, and the 3x3 solves are done by
Gaussian elimination with partial pivoting. Results agree with the reference to rounding
(tests/test_plant_fast.py checks 1e-9 over seconds of varied commands for every friction model).

Parameter packing (float64 (P_ROWS, 3), see :func:`pack_params`): one row per per-joint
vector, in the order of ``_ROWS``; scalars (return pressure) are repeated on a row.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from excavator_control.core.fastdyn import AVAILABLE, njit, rigid_body, solve3

if TYPE_CHECKING:
    from .plant import Plant

__all__ = ["AVAILABLE", "FRICTION_CODES", "pack_params", "plant_substeps"]

#: friction model -> integer code of the kernel
FRICTION_CODES = {"viscous": 0, "stribeck": 1, "lugre": 2, "cylinder": 3}

_ROWS = (
    "I_a",
    "b",
    "K",
    "D",
    "k_h",
    "k_q",
    "tau_min",
    "tau_max",  # 0-7
    "fc",
    "fs",
    "vs",
    "eps",
    "s0",
    "s1",  # 8-13 friction
    "A",
    "B",
    "r",
    "pr",  # 14-17 hydraulics (pr repeated)
    "c_r",
    "x1e",
    "x2e",
    "x3e",
    "x4e",
    "x5e",
    "x1r",
    "x2r",
    "x3r",
    "x4r",
    "x5r",  # 18-28 cylinder
)
P_ROWS = len(_ROWS)


def pack_params(plant: Plant) -> np.ndarray:
    """The kernel's parameter array of a :class:`plant.Plant`."""
    p = plant.params
    f = p.friction
    P = np.zeros((P_ROWS, 3))
    vals = {
        "I_a": plant.I_a,
        "b": plant.b,
        "K": plant.K,
        "D": plant.D,
        "k_h": plant.k_h,
        "k_q": plant.k_q,
        "tau_min": plant.tau_min,
        "tau_max": plant.tau_max,
        "fc": f.coulomb_nm,
        "fs": f.static_nm,
        "vs": f.stribeck_velocity_rad_s,
        "eps": f.smoothing_velocity_rad_s,
        "s0": f.lugre_sigma0_nm_rad,
        "s1": f.lugre_sigma1_nm_s_rad,
        "A": plant._A,
        "B": plant._B,
        "r": plant._r,
        "pr": (p.hydraulics.return_pressure_pa,) * 3,
    }
    c = f.cylinder
    if c is not None:
        vals.update(
            c_r=c.moment_arm_m,
            x1e=c.x1_extend_n,
            x2e=c.x2_extend_s_m,
            x3e=c.x3_extend_m2,
            x4e=c.x4_extend_m2,
            x5e=c.x5_extend_n_s_m,
            x1r=c.x1_retract_n,
            x2r=c.x2_retract_s_m,
            x3r=c.x3_retract_m2,
            x4r=c.x4_retract_m2,
            x5r=c.x5_retract_n_s_m,
        )
    else:
        vals["c_r"] = (1.0, 1.0, 1.0)
    for i, name in enumerate(_ROWS):
        if name in vals:
            P[i] = np.asarray(vals[name], dtype=float)
    return P


@njit(cache=True)
def _friction(
    model: int,
    vel: NDArray[np.float64],
    tau_h: NDArray[np.float64],
    z: NDArray[np.float64],
    h: float,
    P: NDArray[np.float64],
    tau_nl: NDArray[np.float64],
) -> None:  # pragma: no cover - jit
    """Non-viscous friction torque (the reference's ``friction_torque(..., include_viscous=
    False)``) into ``tau_nl``; advances the LuGre state ``z`` in place."""
    for i in range(3):
        v = vel[i]
        if model == 0:
            tau_nl[i] = 0.0
        elif model == 1 or model == 2:
            fc = P[8, i]
            g = fc + (P[9, i] - fc) * math.exp(-((v / P[10, i]) ** 2))
            if model == 1:
                tau_nl[i] = 0.0 + g * math.tanh(v / P[11, i])
            else:
                s0 = P[12, i]
                a = s0 * abs(v) / g
                zi = z[i]
                if a * h < 1e-12:
                    zn = zi + v * h
                else:
                    zss = v / a
                    zn = zss + (zi - zss) * math.exp(-a * h)
                zdot = (zn - zi) / h
                z[i] = zn
                tau_nl[i] = (0.0 + s0 * zn) + P[13, i] * zdot
        else:
            # chamber pressures of the plant (low side at return pressure)
            A = P[14, i]
            B = P[15, i]
            pr = P[17, i]
            F = tau_h[i] / P[16, i]
            if F >= pr * (A - B):
                pa = (F + pr * B) / A
                pb = pr
            else:
                pa = pr
                pb = (pr * A - F) / B
            r = P[18, i]
            vc = r * v
            dp = abs(pa - pb)
            f_ext = P[19, i] * math.exp(-P[20, i] * abs(vc)) + P[21, i] * dp + P[22, i] * pb
            f_ret = P[24, i] * math.exp(-P[25, i] * abs(vc)) + P[26, i] * dp + P[27, i] * pb
            eps = P[11, i] * r
            th_ = math.tanh(vc / eps)
            s = 0.5 * (1.0 + th_)
            x5 = P[23, i] if vc >= 0 else P[28, i]
            visc = x5 * vc
            force = th_ * (s * f_ext + (1.0 - s) * f_ret) + visc
            tau_nl[i] = 0.0 + r * force


@njit(cache=True)
def plant_substeps(
    X: NDArray[np.float64],
    u_sat: NDArray[np.float64],
    a_valve: NDArray[np.float64],
    n: int,
    h: float,
    compliant: bool,
    model: int,
    P: NDArray[np.float64],
    consts: NDArray[np.float64],
    inertia: NDArray[np.float64],
    g0: float,
) -> None:  # pragma: no cover - jit
    """``n`` sub-steps of ``h`` on the state ``X`` (7, 3), in place: rows q, qd, theta_a,
    omega_a, tau_h, spool, z (the order of :class:`plant.PlantState`)."""
    q = X[0]
    qd = X[1]
    th = X[2]
    om = X[3]
    tau_h = X[4]
    xs = X[5]
    z = X[6]
    M = np.empty((3, 3))
    bias = np.empty(3)
    grav = np.empty(3)
    rhs = np.empty(3)
    x = np.empty(3)
    A = np.empty((3, 3))
    tau_nl = np.zeros(3)
    act = np.empty(3)
    for _ in range(n):
        for i in range(3):
            xs[i] = xs[i] + a_valve[i] * (u_sat[i] - xs[i])
        if compliant:
            _friction(model, om, tau_h, z, h, P, tau_nl)
        else:
            _friction(model, qd, tau_h, z, h, P, tau_nl)
        rigid_body(q, qd, consts, inertia, g0, M, bias, grav, False)
        if compliant:
            for i in range(3):
                stretch = th[i] - q[i]
                rhs[i] = (P[2, i] * stretch + P[3, i] * (om[i] - qd[i])) - bias[i]
            solve3(M, rhs, x)
            for i in range(3):
                I = P[0, i]
                b = P[1, i]
                K = P[2, i]
                D = P[3, i]
                stretch = th[i] - q[i]
                qd[i] = qd[i] + h * x[i]
                q[i] = q[i] + h * qd[i]
                om[i] = (I * om[i] + h * (tau_h[i] - K * stretch + D * qd[i] - tau_nl[i])) / (
                    I + h * (b + D)
                )
                th[i] = th[i] + h * om[i]
                act[i] = om[i]
        else:
            for i in range(3):
                for j in range(3):
                    A[i, j] = M[i, j]
                A[i, i] += P[0, i]
            for i in range(3):
                acc = 0.0
                for j in range(3):
                    acc += A[i, j] * qd[j]
                rhs[i] = acc + h * (tau_h[i] - tau_nl[i] - bias[i])
            for i in range(3):
                A[i, i] += h * P[1, i]
            solve3(A, rhs, x)
            for i in range(3):
                qd[i] = x[i]
                q[i] = q[i] + h * qd[i]
                th[i] = q[i]
                om[i] = qd[i]
                act[i] = qd[i]
        for i in range(3):
            t = tau_h[i] + h * P[4, i] * (P[5, i] * xs[i] - act[i])
            tau_h[i] = min(max(t, P[6, i]), P[7, i])


def warm_up() -> float:
    """Compile (or load from numba's on-disk cache) every kernel of the hot loops: the plant's,
    the controller model's and the OSC law's. Returns the wall time it took, s. ``scripts/
    setup.sh`` calls it once so that nodes and tests start on a warm cache; without numba it
    does nothing."""
    import time

    from excavator_control.core import fastdyn

    t0 = time.perf_counter()
    if not fastdyn.AVAILABLE:
        return 0.0
    consts = np.array([[1.5, 0.8, 0.4], [60.0, 35.0, 14.0], [0.7, 0.2, 0.2], [0.3, 0.2, 0.1]])
    inertia = np.array([10.0, 4.5, 0.5])
    q = np.array([0.3, -0.7, -1.2])
    qd = np.array([0.1, -0.2, 0.3])
    ones = np.ones(3)
    P = np.ones((P_ROWS, 3))
    for code in FRICTION_CODES.values():
        for compliant in (True, False):
            X = np.zeros((7, 3))
            X[0] = q
            plant_substeps(
                X, ones * 0.1, ones * 0.01, 1, 1e-4, compliant, code, P, consts, inertia, 9.81
            )
    for compliant in (True, False):
        fastdyn.model_substeps(
            q.copy(),
            qd.copy(),
            q.copy(),
            qd.copy(),
            ones,
            1,
            1e-4,
            ones,
            ones,
            ones,
            ones,
            compliant,
            consts,
            inertia,
            9.81,
        )
    out = np.empty((6, 3))
    for mode in fastdyn.MODE_CODES.values():
        for fb in (True, False):
            fastdyn.osc_law(
                mode,
                q,
                qd,
                ones,
                ones,
                ones,
                ones,
                ones,
                ones,
                ones,
                ones,
                ones * 1e4,
                fb,
                fb,
                consts,
                inertia,
                9.81,
                out,
            )
    rows = np.tile(q, (2, 1))
    for compliant in (True, False):  # the compensation cacher's whole-table loop
        fastdyn.cache_run(
            0, 2, q.copy(), qd.copy(), q.copy(), qd.copy(), rows, rows * 0.0, rows * 0.0,
            ones, ones, ones, ones, ones * 1e4, True, False, consts, inertia, 9.81,
            1, 1e-4, ones, ones, ones, ones, compliant, consts, inertia, 9.81,
            np.zeros((2, 3)), np.zeros((2, 3)), np.zeros((2, 3)), np.zeros(1, dtype=np.int64),
        )
    M, v, g, kin = np.empty((3, 3)), np.empty(3), np.empty(3), np.empty((6, 3))
    fastdyn.rigid_body(q, qd, consts, inertia, 9.81, M, v, g, True)
    fastdyn.terms_all(q, qd, consts, inertia, 9.81, kin)
    return time.perf_counter() - t0
