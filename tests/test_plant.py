"""The reference plant of valve_sim: energy balance and passivity, determinism, equilibrium,
valve and hydraulic limits, the stiff mode, and the sensor model.

Energy figures are relative to the *oscillation* energy ``E(0) - E_eq`` of the perturbation
(``E_eq`` = stored energy of the equilibrium the run starts from), not to the total stored
energy, whose gravity part depends on an arbitrary datum and would make any drift look tiny.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from excavator_sim.core.plant import Plant, PlantParams, SensorParams, load_plant_params, step
from excavator_sim.core.sensors import SensorModel

DT = 2e-3  # sensor period, s
QD0 = np.array([0.2, -0.3, 0.5])  # perturbation: joint (and actuator) velocities, rad/s


@pytest.fixture(scope="module")
def loaded(repo_root):
    return load_plant_params(repo_root / "config" / "plant.yaml")


@pytest.fixture(scope="module")
def pp(loaded) -> PlantParams:
    return loaded[0]


@pytest.fixture(scope="module")
def arm(loaded):
    return loaded[1]


def _no_friction(pp: PlantParams) -> PlantParams:
    return replace(
        pp, friction=replace(pp.friction, model="viscous", viscous_nm_s_rad=(0.0, 0.0, 0.0))
    )


def _perturbed(plant: Plant):
    s0 = plant.initial_state()
    s = s0.copy()
    s.qd = QD0.copy()
    s.omega_a = QD0.copy()
    return s0, s


def _run_energy(plant: Plant, duration_s: float):
    """Zero spool from a perturbed equilibrium: (energy above equilibrium per sample, tau_h)."""
    s0, s = _perturbed(plant)
    e_eq = plant.energy(s0)
    n = int(round(duration_s / DT))
    E = np.empty(n + 1)
    tau = np.empty((n + 1, 3))
    E[0], tau[0] = plant.energy(s) - e_eq, s.tau_h
    for k in range(n):
        s = plant.step(s, np.zeros(3), DT)
        E[k + 1], tau[k + 1] = plant.energy(s) - e_eq, s.tau_h
    return E, tau


def _assert_off_the_clamp(plant: Plant, tau: np.ndarray) -> None:
    """The relief-valve clamp is not energy-conserving: these tests must stay away from it."""
    assert np.all(tau > plant.tau_min + 0.1 * (plant.tau_max - plant.tau_min))
    assert np.all(tau < plant.tau_max - 0.1 * (plant.tau_max - plant.tau_min))


# ----------------------------------------------------------------------------- energy
def test_energy_conserved_without_friction_and_damping(pp, arm):
    """Compliant plant, no friction, springs with zeta = 0, spool neutral: stored energy drift
    over 10 s stays below 1.5 % of the oscillation energy (found: ~0.7 % peak, oscillating,
    no secular trend: the mean over the last second is within 0.05 % of the first's)."""
    p = replace(_no_friction(pp), compliance=replace(pp.compliance, damping_ratio=(0.0, 0.0, 0.0)))
    plant = Plant(p, arm)
    E, tau = _run_energy(plant, 10.0)
    _assert_off_the_clamp(plant, tau)
    rel = (E - E[0]) / E[0]
    assert E[0] > 1.0  # a real perturbation (J)
    assert np.abs(rel).max() < 0.015, f"energy drift {np.abs(rel).max():.3%}"
    spf = int(1.0 / DT)
    trend = rel[-spf:].mean() - rel[:spf].mean()
    assert abs(trend) < 2e-3, f"secular energy trend {trend:.3%} over 9 s"


def test_energy_conserved_in_stiff_mode_without_friction(pp, arm):
    p = replace(_no_friction(pp), compliance=replace(pp.compliance, enabled=False))
    plant = Plant(p, arm)
    E, tau = _run_energy(plant, 5.0)
    _assert_off_the_clamp(plant, tau)
    rel = (E - E[0]) / E[0]
    assert np.abs(rel).max() < 0.015
    spf = int(1.0 / DT)
    assert abs(rel[-spf:].mean() - rel[:spf].mean()) < 2e-3


@pytest.mark.parametrize("model", ["lugre", "viscous", "stribeck"])
def test_friction_only_dissipates(pp, arm, model):
    """Default plant friction (and its viscous / Stribeck variants), zero input: the stored
    energy never rises from one sample to the next by more than 1e-4 of the initial oscillation
    energy (found: < 1e-5 for LuGre, whose bristle energy is not counted), and is gone in 5 s
    (LuGre's stiction keeps a little: the arm sticks slightly off the equilibrium)."""
    plant = Plant(replace(pp, friction=replace(pp.friction, model=model)), arm)
    E, tau = _run_energy(plant, 5.0)
    _assert_off_the_clamp(plant, tau)
    rises = np.diff(E) / E[0]
    assert rises.max() < 1e-4, f"energy rose by {rises.max():.2e} of E0 in one sample"
    assert E[-1] < 1e-3 * E[0]
    assert np.all(E > -1e-3 * E[0])


def test_spring_damping_alone_dissipates(pp, arm):
    """No friction, springs with their zeta > 0: energy decays to equilibrium. Per sample it may
    rise by the integrator's energy error of the fast oil-column modes (found: up to 0.5 % of E0
    at h = 0.2 ms, 0.05 % at 0.05 ms; it is in the first sample after the kick), and its
    maximum over every 0.1 s window is non-increasing."""
    plant = Plant(_no_friction(pp), arm)
    assert np.all(plant.D > 0)
    E, tau = _run_energy(plant, 5.0)
    _assert_off_the_clamp(plant, tau)
    assert (np.diff(E) / E[0]).max() < 0.01
    assert E[1:].max() < 1.01 * E[0]
    w = E[: len(E) - (len(E) % 50)].reshape(-1, 50).max(axis=1)
    assert np.all(np.diff(w) <= 1e-9 * E[0])
    assert abs(E[-1]) < 1e-6 * E[0]


# ----------------------------------------------------------------------------- determinism
def test_two_runs_identical_bit_for_bit(pp, arm):
    rng = np.random.default_rng(42)
    u_seq = rng.uniform(-1.3, 1.3, size=(300, 3))  # includes saturated commands
    runs = []
    for _ in range(2):
        plant = Plant(pp, arm)
        s = plant.initial_state()
        traj = []
        for u in u_seq:
            s = plant.step(s, u, DT)
            traj.append(
                np.concatenate([[s.t], s.q, s.qd, s.theta_a, s.omega_a, s.tau_h, s.spool, s.z])
            )
        runs.append(np.array(traj))
    assert np.array_equal(runs[0], runs[1])
    assert np.all(np.isfinite(runs[0]))


def test_step_does_not_modify_its_input_and_functional_form_agrees(pp, arm):
    plant = Plant(pp, arm)
    s = plant.initial_state()
    before = s.copy()
    u = np.array([0.2, -0.1, 0.4])
    a = plant.step(s, u, DT)
    for f in ("q", "qd", "theta_a", "omega_a", "tau_h", "spool", "z"):
        assert np.array_equal(getattr(s, f), getattr(before, f))
    b = step(s, u, plant, DT)
    assert np.array_equal(a.q, b.q) and np.array_equal(a.tau_h, b.tau_h)
    assert a.t == pytest.approx(DT)


def test_step_rejects_non_finite_command(pp, arm):
    plant = Plant(pp, arm)
    with pytest.raises(ValueError, match="non-finite"):
        plant.step(plant.initial_state(), np.array([0.0, np.nan, 0.0]), DT)
    with pytest.raises(ValueError, match="non-finite"):
        plant.step(plant.initial_state(), np.array([np.inf, 0.0, 0.0]), DT)


def test_substeps_do_not_exceed_step_s(pp, arm):
    """A sensor period of 2 ms splits into equal sub-steps of at most step_s: the same motion
    computed as 1 x 2 ms or as 2 x 1 ms steps agrees to round-off when step_s divides both."""
    p = replace(pp, step_s=2.5e-4)
    plant = Plant(p, arm)
    u = np.array([0.3, -0.2, 0.5])
    a = plant.step(plant.initial_state(), u, 2e-3)
    b = plant.step(plant.step(plant.initial_state(), u, 1e-3), u, 1e-3)
    np.testing.assert_allclose(a.q, b.q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.tau_h, b.tau_h, rtol=1e-9)


# ----------------------------------------------------------------------------- equilibrium
@pytest.mark.parametrize("compliant", [True, False])
def test_initial_state_is_an_equilibrium(pp, arm, compliant):
    p = pp if compliant else replace(pp, compliance=replace(pp.compliance, enabled=False))
    plant = Plant(p, arm)
    s0 = plant.initial_state()
    np.testing.assert_allclose(s0.q, np.radians(pp.initial_joint_deg))
    # held by the springs (pre-loaded) and the oil column
    np.testing.assert_allclose(plant.spring_torque(s0), plant.arm.gravity(s0.q), rtol=1e-12)
    np.testing.assert_allclose(s0.tau_h, plant.arm.gravity(s0.q), rtol=1e-12)
    s = s0
    for _ in range(int(2.0 / DT)):
        s = plant.step(s, np.zeros(3), DT)
        assert np.abs(s.q - s0.q).max() < 1e-4
    assert np.abs(s.qd).max() < 1e-6


def test_initial_state_equilibrium_at_other_poses(pp, arm):
    plant = Plant(pp, arm)
    rng = np.random.default_rng(5)
    for _ in range(3):
        q0 = rng.uniform(arm.lower_rad + 0.2, arm.upper_rad - 0.2)
        s0 = plant.initial_state(q0)
        s = s0
        for _ in range(int(0.5 / DT)):
            s = plant.step(s, np.zeros(3), DT)
        assert np.abs(s.q - q0).max() < 1e-4


# ----------------------------------------------------------------------------- valve, hydraulics
def test_spool_saturates_at_unit_command(pp, arm):
    plant = Plant(pp, arm)
    s0 = plant.initial_state()
    for sign in (1.0, -1.0):
        a, b = s0, s0
        for _ in range(50):
            a = plant.step(a, sign * np.array([1.0, 1.0, 1.0]), DT)
            b = plant.step(b, sign * np.array([7.0, 1.5, 1e6]), DT)
        assert np.array_equal(a.spool, b.spool) and np.array_equal(a.q, b.q)
        assert np.all(np.abs(a.spool) <= 1.0)
        # the first-order spool has reached its stop after 50 valve time constants
        np.testing.assert_allclose(a.spool, sign * np.ones(3), atol=1e-6)


def test_spool_is_first_order_with_the_configured_bandwidth(pp, arm):
    plant = Plant(pp, arm)
    T_v = 1.0 / (2 * np.pi * np.asarray(pp.valve.bandwidth_hz))
    s = plant.step(plant.initial_state(), np.full(3, 0.5), 1e-3)
    np.testing.assert_allclose(s.spool, 0.5 * (1 - np.exp(-1e-3 / T_v)), rtol=1e-12)


@pytest.mark.parametrize("compliant", [True, False])
def test_steady_state_speed_is_the_valve_flow(pp, arm, compliant):
    """Constant spool, no load limit reached: the actuator moves at k_q x_s (oil column at
    rest means flow in = piston flow)."""
    p = pp if compliant else replace(pp, compliance=replace(pp.compliance, enabled=False))
    plant = Plant(p, arm)
    u = np.array([0.3, -0.3, 0.3])
    s = plant.initial_state()
    for _ in range(int(0.8 / DT)):
        s = plant.step(s, u, DT)
    target = np.asarray(pp.valve.flow_gain_rad_s) * u
    np.testing.assert_allclose(s.omega_a, target, rtol=0.03 if compliant else 0.005)
    if not compliant:
        assert np.array_equal(s.theta_a, s.q) and np.array_equal(s.omega_a, s.qd)


def test_hydraulic_torque_bounded_by_supply(pp, arm):
    """Full spool against a nearly blocked actuator (huge viscous friction): tau_h climbs to
    the supply-pressure limit and stays exactly within torque_limits_nm."""
    lo, hi = pp.hydraulics.torque_limits_nm()
    plant = Plant(
        replace(
            pp, friction=replace(pp.friction, model="viscous", viscous_nm_s_rad=(1e8, 1e8, 1e8))
        ),
        arm,
    )
    for sign, bound in ((1.0, hi), (-1.0, lo)):
        s = plant.initial_state()
        for _ in range(int(0.3 / DT)):
            s = plant.step(s, np.full(3, sign), DT)
            assert np.all(s.tau_h >= lo) and np.all(s.tau_h <= hi)
        np.testing.assert_allclose(s.tau_h, bound, rtol=1e-12)
    # the limits are supply on one side, return on the other: tau = (p_a A - p_b B) r
    h = pp.hydraulics
    A, B, r = (np.asarray(x) for x in (h.cap_area_m2, h.rod_area_m2, h.moment_arm_m))
    np.testing.assert_allclose(hi, (h.supply_pressure_pa * A - h.return_pressure_pa * B) * r)
    np.testing.assert_allclose(lo, (h.return_pressure_pa * A - h.supply_pressure_pa * B) * r)
    assert np.all(lo < 0) and np.all(hi > 0)


def test_chamber_pressures_round_trip(pp, arm):
    plant = Plant(pp, arm)
    h = pp.hydraulics
    for tau in np.linspace(plant.tau_min, plant.tau_max, 201):
        p_a, p_b = plant.chamber_pressures(tau)
        np.testing.assert_allclose(
            plant.torque_from_pressures(p_a, p_b), tau, rtol=1e-12, atol=1e-9
        )
        # physical pressures: between return and supply, the low side at return
        assert np.all(p_a >= h.return_pressure_pa * (1 - 1e-12)) and np.all(
            p_b >= h.return_pressure_pa * (1 - 1e-12)
        )
        assert np.all(p_a <= h.supply_pressure_pa * (1 + 1e-12)) and np.all(
            p_b <= h.supply_pressure_pa * (1 + 1e-12)
        )
        assert np.all(np.isclose(np.minimum(p_a, p_b), h.return_pressure_pa, rtol=1e-12))
    p_a, p_b = plant.chamber_pressures(plant.tau_max)
    np.testing.assert_allclose(p_a, h.supply_pressure_pa, rtol=1e-12)
    p_a, p_b = plant.chamber_pressures(plant.tau_min)
    np.testing.assert_allclose(p_b, h.supply_pressure_pa, rtol=1e-12)


def test_energy_counts_every_store(pp, arm):
    plant = Plant(pp, arm)
    s = plant.initial_state()
    e0 = plant.energy(s)
    s2 = s.copy()
    s2.omega_a = s2.omega_a + np.array([0.1, 0.0, 0.0])
    assert plant.energy(s2) - e0 == pytest.approx(0.5 * plant.I_a[0] * 0.01, rel=1e-9)
    s3 = s.copy()
    s3.tau_h = s3.tau_h + np.array([0.0, 100.0, 0.0])
    assert plant.energy(s3) - e0 == pytest.approx(
        ((s.tau_h[1] + 100.0) ** 2 - s.tau_h[1] ** 2) / (2 * plant.k_h[1]), rel=1e-9
    )


def test_compliance_gains_from_frequencies(pp, arm):
    plant = Plant(pp, arm)
    Mjj = np.diag(plant.arm.mass_matrix(np.radians(pp.compliance.reference_joint_deg)))
    w = 2 * np.pi * np.asarray(pp.compliance.natural_frequency_hz)
    np.testing.assert_allclose(plant.K, Mjj * w**2, rtol=1e-12)
    np.testing.assert_allclose(
        plant.D, 2 * np.asarray(pp.compliance.damping_ratio) * Mjj * w, rtol=1e-12
    )


# ----------------------------------------------------------------------------- sensors
def test_sensors_quantise_to_the_encoder_resolution(pp, arm):
    sp = replace(
        pp.sensors,
        encoder_offset_counts=(1000, -20, 7),
        encoder_sign=(1, -1, 1),
        pressure_noise_std_pa=0.0,
    )
    plant = Plant(replace(pp, sensors=sp), arm)
    sensors = SensorModel(plant)
    cpr = np.asarray(sp.encoder_counts_per_rad)
    rng = np.random.default_rng(0)
    for _ in range(200):
        s = plant.initial_state(rng.uniform(arm.lower_rad, arm.upper_rad))
        counts, p_a, p_b = sensors.read(s)
        assert counts.dtype == np.int32
        q_dec = (
            np.asarray(sp.encoder_sign)
            * (counts.astype(float) - np.asarray(sp.encoder_offset_counts))
            / cpr
        )
        assert np.all(np.abs(q_dec - s.q) <= 0.5 / cpr + 1e-12)
        np.testing.assert_array_equal(
            counts,
            np.round(np.asarray(sp.encoder_sign) * s.q * cpr).astype(np.int64)
            + np.asarray(sp.encoder_offset_counts),
        )
        pa_true, pb_true = plant.chamber_pressures(s.tau_h)
        np.testing.assert_array_equal(p_a, pa_true)
        np.testing.assert_array_equal(p_b, pb_true)
    # one count is the configured resolution
    s = plant.initial_state(np.zeros(3))
    s.q = np.array([0.51, 0.0, 1.49]) / cpr
    counts, _, _ = sensors.read(s)
    np.testing.assert_array_equal(counts - np.asarray(sp.encoder_offset_counts), [1, 0, 1])


def test_pressure_noise_is_seeded(pp, arm):
    assert pp.sensors.pressure_noise_std_pa > 0
    plant = Plant(pp, arm)
    s = plant.initial_state()

    def reads(seed: int, n: int = 2000):
        pl = Plant(replace(pp, sensors=replace(pp.sensors, seed=seed)), arm)
        sm = SensorModel(pl)
        out = [sm.read(s) for _ in range(n)]
        return np.array([np.concatenate([o[1], o[2]]) for o in out]), np.array([o[0] for o in out])

    a, ca = reads(1)
    b, cb = reads(1)
    c, _ = reads(2)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    assert np.all(ca == ca[0])  # encoders are not noisy
    truth = np.concatenate(plant.chamber_pressures(s.tau_h))
    std = (a - truth).std(axis=0)
    np.testing.assert_allclose(std, pp.sensors.pressure_noise_std_pa, rtol=0.1)
    assert np.all(a >= 0.0)


def test_sensor_params_validation():
    with pytest.raises(ValueError, match="encoder_sign"):
        SensorParams(encoder_counts_per_rad=(1.0, 1.0, 1.0), encoder_sign=(1, 0, 1))
    with pytest.raises(ValueError, match="pressure_noise_std_pa"):
        SensorParams(encoder_counts_per_rad=(1.0, 1.0, 1.0), pressure_noise_std_pa=-1.0)


def test_sensor_read_matches_its_reference_form_bit_for_bit(pp, arm) -> None:
    """SensorModel.read (Python floats) gives exactly what read_reference (numpy) gives: the
    same counts, pressures and noise draws, so lockstep results do not change."""
    plant = Plant(pp, arm)
    fast, ref = SensorModel(plant), SensorModel(plant)
    s = plant.initial_state()
    rng = np.random.default_rng(7)
    h = pp.hydraulics
    thr = h.return_pressure_pa * (np.asarray(h.cap_area_m2) - np.asarray(h.rod_area_m2))
    pushed = pulled = False
    for k in range(400):
        u = np.clip(rng.normal(0.0, 0.6, 3), -1, 1) if k % 50 < 40 else np.zeros(3)
        s = plant.step(s, u, 0.002)
        a, b = fast.read(s), ref.read_reference(s)
        for x, y in zip(a, b, strict=True):
            assert x.dtype == y.dtype and np.array_equal(x, y), (k, x, y)
        force = s.tau_h / np.asarray(h.moment_arm_m)
        pushed |= bool((force >= thr).any())
        pulled |= bool((force < thr).any())
    assert pushed and pulled  # both branches of the pressure split were compared
