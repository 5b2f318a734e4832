"""Compiled (numba) closed-form rigid body of the planar three-link arm, and the small kernels
built on it: the controller model's forward simulation and the OSC law.

Why: pinocchio called from Python costs ~16 us per full model evaluation and the integrators
call it every 0.2-0.5 ms sub-step; the closed form below, compiled, costs well under 1 us.
pinocchio stays the reference (tests compare the two to ~1e-12) and is still used for the
URDF, the energy functions and everything that is not in a hot loop.

Closed form (x forward, y up, gravity along -y; absolute link angles ``phi_k = q_0 + .. + q_k``,
``e(phi) = (cos phi, sin phi)``, ``S`` = rotation by +90 deg): the centre of mass of link k is
``p_k = sum_{j<k} L_j e(phi_j) + R(phi_k) c_k``; column i of its Jacobian is
``sum over the terms of links j >= i of S r_j``; its acceleration at zero ``qdd`` is
``- sum_j w_j^2 r_j`` (``w_j = phi_j dot``). Then ``M = sum_k m_k Jv_k^T Jv_k + I_k Jw_k^T Jw_k``
(``Jw_k = [1 .. 1 0 ..]``), ``C qd = sum_k m_k Jv_k^T a_k`` (in the plane ``w x I w = 0``) and
``g = sum_k m_k g0 (d y_k / d q)``.

``ARM_CONSTS`` layout (float64 (4, 3)): row 0 link lengths, row 1 masses, rows 2-3 centre of
mass x, y in the link frames; inertias and gravity go separately (``inertia``, ``g0``) as masses
and inertias already include ``mass_scale``.

If numba cannot be imported, or the environment sets ``EXCAVATOR_NO_NUMBA=1`` (benchmarks use
it for the baseline), :data:`AVAILABLE` is False and the callers keep their pinocchio / numpy
reference paths (same results to rounding, slower).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

if TYPE_CHECKING:
    from .arm import ArmParams

    _F = TypeVar("_F", bound=Callable[..., Any])

    # numba has no type hints: its njit would be Any and make every kernel untyped. As the
    # type checker sees it, ``@njit(...)`` keeps the kernel's signature.
    AVAILABLE: bool

    def njit(*args: Any, **kwargs: Any) -> Callable[[_F], _F]: ...

else:
    try:  # pragma: no cover - exercised by the import itself
        if os.environ.get("EXCAVATOR_NO_NUMBA", "") not in ("", "0"):
            raise ImportError("EXCAVATOR_NO_NUMBA is set")
        from numba import njit

        AVAILABLE = True
    except ImportError:  # pragma: no cover - only without numba
        AVAILABLE = False

        def njit(*args: Any, **kwargs: Any) -> Any:
            def deco(f: Any) -> Any:
                return f

            if len(args) == 1 and callable(args[0]) and not kwargs:
                return args[0]
            return deco


__all__ = [
    "AVAILABLE",
    "arm_consts",
    "rigid_body",
    "terms_all",
    "solve3",
    "model_substeps",
    "osc_law",
    "cache_run",
    "MODE_CODES",
    "LawParams",
    "ModelKernelParams",
]

_F64 = NDArray[np.float64]
#: :func:`osc_law`'s parameters after its inputs (``OscLaw.kernel_params``): actuator inertia,
#: viscous friction, kp, kd, effort limit, feedback, gravity compensation, arm constants, link
#: inertias, gravity.
LawParams = tuple[_F64, _F64, _F64, _F64, _F64, bool, bool, _F64, _F64, float]
#: :func:`model_substeps`'s parameters after the state, torque and sub-steps
#: (``ModelSim.kernel_params``): actuator inertia, viscous friction, spring stiffness and
#: damping, compliant, arm constants, link inertias, gravity.
ModelKernelParams = tuple[_F64, _F64, _F64, _F64, bool, _F64, _F64, float]

#: OSC law modes as integers for the compiled law.
MODE_CODES = {"hold": 0, "none": 1, "online": 2, "cached": 3}
_ONLINE = MODE_CODES["online"]  # (a compile-time constant of cache_run)


def as_f64(x: ArrayLike) -> np.ndarray:
    """``x`` as a writeable C-contiguous float64 array (copied only when it is not one): the
    one array type the kernels are compiled for (a read-only or strided input would make numba
    compile another specialisation at run time)."""
    if (
        type(x) is np.ndarray
        and x.dtype == np.float64
        and x.flags.c_contiguous
        and x.flags.writeable
    ):
        return x
    return np.array(x, dtype=np.float64, order="C")


def arm_consts(params: ArmParams) -> tuple[np.ndarray, np.ndarray, float]:
    """``(consts (4,3), inertia (3,), g0)`` from an :class:`ArmParams` (``mass_scale`` applied
    exactly as :func:`arm.urdf_from_params` applies it)."""
    s = params.mass_scale
    c = np.zeros((4, 3))
    c[0] = [float(x) for x in params.link_length_m]
    c[1] = [float(m) * s for m in params.link_mass_kg]
    c[2] = [float(cc[0]) for cc in params.link_com_m]
    c[3] = [float(cc[1]) for cc in params.link_com_m]
    inertia = np.array([float(i) * s for i in params.link_inertia_com_kgm2])
    return c, inertia, float(params.gravity_m_s2)


@njit(cache=True, fastmath=False)
def rigid_body(
    q: NDArray[np.float64],
    qd: NDArray[np.float64],
    consts: NDArray[np.float64],
    inertia: NDArray[np.float64],
    g0: float,
    M: NDArray[np.float64],
    bias: NDArray[np.float64],
    grav: NDArray[np.float64],
    want_split: bool,
) -> None:  # pragma: no cover - jit
    """Fill ``M`` (3,3), ``bias`` (3,) and ``grav`` (3,) at ``(q, qd)``.

    ``want_split``: ``bias`` = ``C qd`` only (True) or ``C qd + g`` (False, pinocchio's
    ``nonLinearEffects``).
    """
    L0 = consts[0, 0]
    L1 = consts[0, 1]
    phi0 = q[0]
    phi1 = q[0] + q[1]
    phi2 = phi1 + q[2]
    w0 = qd[0]
    w1 = qd[0] + qd[1]
    w2 = w1 + qd[2]
    c0 = math.cos(phi0)
    s0 = math.sin(phi0)
    c1 = math.cos(phi1)
    s1 = math.sin(phi1)
    c2 = math.cos(phi2)
    s2 = math.sin(phi2)
    # terms r (2-vectors) per link: pin-to-pin L_j e(phi_j) and the com offset R(phi_k) c_k
    rp0x = L0 * c0
    rp0y = L0 * s0
    rp1x = L1 * c1
    rp1y = L1 * s1
    rc0x = c0 * consts[2, 0] - s0 * consts[3, 0]
    rc0y = s0 * consts[2, 0] + c0 * consts[3, 0]
    rc1x = c1 * consts[2, 1] - s1 * consts[3, 1]
    rc1y = s1 * consts[2, 1] + c1 * consts[3, 1]
    rc2x = c2 * consts[2, 2] - s2 * consts[3, 2]
    rc2y = s2 * consts[2, 2] + c2 * consts[3, 2]
    for i in range(3):
        bias[i] = 0.0
        grav[i] = 0.0
        for j in range(3):
            M[i, j] = 0.0
    Jx = np.zeros(3)
    Jy = np.zeros(3)
    for k in range(3):
        m = consts[1, k]
        # Jacobian columns of com k: S r = (-r_y, r_x)
        if k == 0:
            Jx[0] = -rc0y
            Jy[0] = rc0x
            Jx[1] = 0.0
            Jy[1] = 0.0
            Jx[2] = 0.0
            Jy[2] = 0.0
            ax = -(w0 * w0) * rc0x
            ay = -(w0 * w0) * rc0y
        elif k == 1:
            Jx[1] = -rc1y
            Jy[1] = rc1x
            Jx[0] = Jx[1] - rp0y
            Jy[0] = Jy[1] + rp0x
            Jx[2] = 0.0
            Jy[2] = 0.0
            ax = -(w0 * w0) * rp0x - (w1 * w1) * rc1x
            ay = -(w0 * w0) * rp0y - (w1 * w1) * rc1y
        else:
            Jx[2] = -rc2y
            Jy[2] = rc2x
            Jx[1] = Jx[2] - rp1y
            Jy[1] = Jy[2] + rp1x
            Jx[0] = Jx[1] - rp0y
            Jy[0] = Jy[1] + rp0x
            ax = -(w0 * w0) * rp0x - (w1 * w1) * rp1x - (w2 * w2) * rc2x
            ay = -(w0 * w0) * rp0y - (w1 * w1) * rp1y - (w2 * w2) * rc2y
        Ik = inertia[k]
        for i in range(k + 1):
            for j in range(k + 1):
                M[i, j] += m * (Jx[i] * Jx[j] + Jy[i] * Jy[j]) + Ik
            bias[i] += m * (Jx[i] * ax + Jy[i] * ay)
            grav[i] += m * g0 * Jy[i]
    if not want_split:
        for i in range(3):
            bias[i] += grav[i]


@njit(cache=True)
def terms_all(
    q: NDArray[np.float64],
    qd: NDArray[np.float64],
    consts: NDArray[np.float64],
    inertia: NDArray[np.float64],
    g0: float,
    out: NDArray[np.float64],
) -> None:  # pragma: no cover - jit
    """All terms of :meth:`ArmModel.terms` into ``out`` (6, 3): rows 0 pose, 1-3 ``J``,
    4 ``J̇ q̇``, 5 unused; and separately ``M``/``v``/``g`` via :func:`rigid_body`."""
    L0 = consts[0, 0]
    L1 = consts[0, 1]
    L2 = consts[0, 2]
    phi0 = q[0]
    phi1 = q[0] + q[1]
    phi2 = phi1 + q[2]
    w0 = qd[0]
    w1 = qd[0] + qd[1]
    w2 = w1 + qd[2]
    x0 = L0 * math.cos(phi0)
    y0 = L0 * math.sin(phi0)
    x1 = L1 * math.cos(phi1)
    y1 = L1 * math.sin(phi1)
    x2 = L2 * math.cos(phi2)
    y2 = L2 * math.sin(phi2)
    out[0, 0] = x0 + x1 + x2
    out[0, 1] = y0 + y1 + y2
    out[0, 2] = q[0] + q[1] + q[2]
    # J rows: x, y, theta
    out[1, 2] = -y2
    out[1, 1] = -y2 - y1
    out[1, 0] = -y2 - y1 - y0
    out[2, 2] = x2
    out[2, 1] = x2 + x1
    out[2, 0] = x2 + x1 + x0
    out[3, 0] = 1.0
    out[3, 1] = 1.0
    out[3, 2] = 1.0
    out[4, 0] = -(w0 * w0) * x0 - (w1 * w1) * x1 - (w2 * w2) * x2
    out[4, 1] = -(w0 * w0) * y0 - (w1 * w1) * y1 - (w2 * w2) * y2
    out[4, 2] = 0.0
    out[5, 0] = 0.0
    out[5, 1] = 0.0
    out[5, 2] = 0.0


@njit(cache=True)
def solve3(
    A: NDArray[np.float64], b: NDArray[np.float64], x: NDArray[np.float64]
) -> None:  # pragma: no cover - jit
    """Solve ``A x = b`` (3x3) by Gaussian elimination with partial pivoting (what LAPACK's
    gesv does, up to rounding). ``A`` and ``b`` are not modified."""
    a = A.copy()
    r = b.copy()
    for c in range(3):
        p = c
        best = abs(a[c, c])
        for i in range(c + 1, 3):
            if abs(a[i, c]) > best:
                best = abs(a[i, c])
                p = i
        if p != c:
            for j in range(3):
                tmp = a[c, j]
                a[c, j] = a[p, j]
                a[p, j] = tmp
            tmp = r[c]
            r[c] = r[p]
            r[p] = tmp
        for i in range(c + 1, 3):
            f = a[i, c] / a[c, c]
            for j in range(c, 3):
                a[i, j] -= f * a[c, j]
            r[i] -= f * r[c]
    for i in range(2, -1, -1):
        acc = r[i]
        for j in range(i + 1, 3):
            acc -= a[i, j] * x[j]
        x[i] = acc / a[i, i]


@njit(cache=True)
def inv3(A: NDArray[np.float64], out: NDArray[np.float64]) -> None:  # pragma: no cover - jit
    """Inverse of a 3x3 matrix by the adjugate; raises ZeroDivisionError when singular."""
    a, b, c = A[0, 0], A[0, 1], A[0, 2]
    d, e, f = A[1, 0], A[1, 1], A[1, 2]
    g, h, i = A[2, 0], A[2, 1], A[2, 2]
    co0 = e * i - f * h
    co1 = f * g - d * i
    co2 = d * h - e * g
    det = a * co0 + b * co1 + c * co2
    if det == 0.0:
        raise ZeroDivisionError("singular matrix")
    out[0, 0] = co0 / det
    out[1, 0] = co1 / det
    out[2, 0] = co2 / det
    out[0, 1] = (c * h - b * i) / det
    out[1, 1] = (a * i - c * g) / det
    out[2, 1] = (b * g - a * h) / det
    out[0, 2] = (b * f - c * e) / det
    out[1, 2] = (c * d - a * f) / det
    out[2, 2] = (a * e - b * d) / det


@njit(cache=True)
def model_substeps(
    q: NDArray[np.float64],
    qd: NDArray[np.float64],
    th: NDArray[np.float64],
    om: NDArray[np.float64],
    tau: NDArray[np.float64],
    n: int,
    h: float,
    I: NDArray[np.float64],
    b: NDArray[np.float64],
    K: NDArray[np.float64],
    D: NDArray[np.float64],
    compliant: bool,
    consts: NDArray[np.float64],
    inertia: NDArray[np.float64],
    g0: float,
) -> None:  # pragma: no cover - jit
    """``n`` sub-steps of ``h`` of :meth:`model.ModelSim.step` (in place on q, qd, th, om)."""
    M = np.empty((3, 3))
    bias = np.empty(3)
    grav = np.empty(3)
    rhs = np.empty(3)
    x = np.empty(3)
    A = np.empty((3, 3))
    for _ in range(n):
        rigid_body(q, qd, consts, inertia, g0, M, bias, grav, False)
        if compliant:
            for i in range(3):
                stretch = th[i] - q[i]
                rhs[i] = (K[i] * stretch + D[i] * (om[i] - qd[i])) - bias[i]
            solve3(M, rhs, x)
            for i in range(3):
                stretch = th[i] - q[i]
                qd[i] = qd[i] + h * x[i]
                q[i] = q[i] + h * qd[i]
                om[i] = (I[i] * om[i] + h * (tau[i] - K[i] * stretch + D[i] * qd[i])) / (
                    I[i] + h * (b[i] + D[i])
                )
                th[i] = th[i] + h * om[i]
        else:
            for i in range(3):
                for j in range(3):
                    A[i, j] = M[i, j]
                A[i, i] += I[i]
            for i in range(3):
                acc = 0.0
                for j in range(3):
                    acc += A[i, j] * qd[j]
                rhs[i] = acc + h * (tau[i] - bias[i])
            for i in range(3):
                A[i, i] += h * b[i]
            solve3(A, rhs, x)
            for i in range(3):
                qd[i] = x[i]
                q[i] = q[i] + h * qd[i]
                th[i] = q[i]
                om[i] = qd[i]


@njit(cache=True)
def _mv(
    A: NDArray[np.float64], x: NDArray[np.float64]
) -> NDArray[np.float64]:  # pragma: no cover - jit
    """``A @ x`` for 3x3 by 3 (no BLAS)."""
    y = np.empty(3)
    for i in range(3):
        y[i] = A[i, 0] * x[0] + A[i, 1] * x[1] + A[i, 2] * x[2]
    return y


@njit(cache=True)
def osc_law(
    mode: int,
    q: NDArray[np.float64],
    qd: NDArray[np.float64],
    x_d: NDArray[np.float64],
    xd_d: NDArray[np.float64],
    xdd_d: NDArray[np.float64],
    ff_in: NDArray[np.float64],
    I: NDArray[np.float64],
    b: NDArray[np.float64],
    kp: NDArray[np.float64],
    kd: NDArray[np.float64],
    emax: NDArray[np.float64],
    feedback: bool,
    grav_comp: bool,
    consts: NDArray[np.float64],
    inertia: NDArray[np.float64],
    g0: float,
    out: NDArray[np.float64],
) -> bool:  # pragma: no cover - jit
    """The OSC law of :class:`osc.OscLaw` (mode codes :data:`MODE_CODES`) into ``out`` (6, 3):
    rows effort (clipped), effort_ff, effort_fb, pose, velocity, error. Returns True when the
    output was clipped."""
    kin = np.empty((6, 3))
    terms_all(q, qd, consts, inertia, g0, kin)
    M = np.empty((3, 3))
    v = np.empty(3)
    g = np.empty(3)
    rigid_body(q, qd, consts, inertia, g0, M, v, g, True)
    J = kin[1:4]
    Ji = np.empty((3, 3))
    inv3(J, Ji)
    xdot = np.empty(3)
    e = np.empty(3)
    ed = np.empty(3)
    for i in range(3):
        xdot[i] = J[i, 0] * qd[0] + J[i, 1] * qd[1] + J[i, 2] * qd[2]
        e[i] = x_d[i] - kin[0, i]
    two_pi = 2.0 * math.pi
    e[2] = ((e[2] + math.pi) % two_pi) - math.pi
    for i in range(3):
        ed[i] = xd_d[i] - xdot[i]
    Mhat = M.copy()
    for i in range(3):
        Mhat[i, i] += I[i]
    fb = np.zeros(3)
    if feedback:
        a = np.empty(3)
        for i in range(3):
            a[i] = kp[i] * e[i] + kd[i] * ed[i]
        c = _mv(Ji, a)
        fb = _mv(Mhat, c)
    if mode == 0 or (mode == 1 and grav_comp):
        ff = g.copy()
    elif mode == 1:
        ff = np.zeros(3)
    elif mode == 2:
        a2 = np.empty(3)
        for i in range(3):
            a2[i] = xdd_d[i] - kin[4, i]
        ff = _mv(Mhat, _mv(Ji, a2))
        for i in range(3):
            ff[i] = ff[i] + v[i] + g[i] + b[i] * qd[i]
    else:
        ff = ff_in.copy()
    clipped = False
    for i in range(3):
        t = ff[i] + fb[i]
        c_ = min(max(t, -emax[i]), emax[i])
        if c_ != t:
            clipped = True
        out[0, i] = c_
        out[1, i] = ff[i]
        out[2, i] = fb[i]
        out[3, i] = kin[0, i]
        out[4, i] = xdot[i]
        out[5, i] = e[i]
    return clipped


@njit(cache=True)
def cache_run(
    k0: int,
    k1: int,
    q: NDArray[np.float64],
    qd: NDArray[np.float64],
    th: NDArray[np.float64],
    om: NDArray[np.float64],
    pose_d: NDArray[np.float64],
    vel_d: NDArray[np.float64],
    acc_d: NDArray[np.float64],
    law_I: NDArray[np.float64],
    law_b: NDArray[np.float64],
    kp: NDArray[np.float64],
    kd: NDArray[np.float64],
    emax: NDArray[np.float64],
    feedback: bool,
    grav_comp: bool,
    law_consts: NDArray[np.float64],
    law_inertia: NDArray[np.float64],
    law_g0: float,
    n_sub: int,
    h: float,
    sim_I: NDArray[np.float64],
    sim_b: NDArray[np.float64],
    K: NDArray[np.float64],
    D: NDArray[np.float64],
    compliant: bool,
    sim_consts: NDArray[np.float64],
    sim_inertia: NDArray[np.float64],
    sim_g0: float,
    efforts: NDArray[np.float64],
    qs: NDArray[np.float64],
    poses: NDArray[np.float64],
    saturations: NDArray[np.int64],
) -> int:  # pragma: no cover - jit
    """Samples ``k0 .. k1 - 1`` of the compensation cacher's loop in one compiled call: at each,
    :func:`osc_law` in mode ``online`` on the model state (``q``, ``qd``, ``th``, ``om``,
    updated in place) against the reference rows ``pose_d[k]``, ``vel_d[k]``, ``acc_d[k]``, the
    effort, joint position and tip pose into row ``k`` of ``efforts``, ``qs``, ``poses``, then
    ``n_sub`` sub-steps of ``h`` of :func:`model_substeps` under that effort. The same kernels
    in the same order as the per-sample Python loop (``cacher._run_stepwise``), so the same
    numbers. Returns -1, or the first ``k`` whose effort is not finite (nothing stepped after
    it); ``saturations[0]`` counts the clipped outputs."""
    out = np.empty((6, 3))
    zero = np.zeros(3)
    tau = np.empty(3)
    for k in range(k0, k1):
        clipped = osc_law(_ONLINE, q, qd, pose_d[k], vel_d[k], acc_d[k], zero, law_I, law_b, kp, kd,
                          emax, feedback, grav_comp, law_consts, law_inertia, law_g0, out)
        if clipped:
            saturations[0] += 1
        finite = True
        for i in range(3):
            efforts[k, i] = out[0, i]
            qs[k, i] = q[i]
            poses[k, i] = out[3, i]
            tau[i] = out[0, i]
            if not math.isfinite(out[0, i]):
                finite = False
        if not finite:
            return k
        model_substeps(q, qd, th, om, tau, n_sub, h, sim_I, sim_b, K, D, compliant,
                       sim_consts, sim_inertia, sim_g0)
    return -1
