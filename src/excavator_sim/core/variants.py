"""Machine variants of the robustness study (bench/bench_variants.py, tests/test_variants.py):
the plant and the controller's model changed alike, as a re-identified model would follow a
changed machine."""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING

from excavator_control.core.paths import config_dir
from excavator_control.core.shapes import triple
from excavator_control.core.trajectory import load_trajectory

if TYPE_CHECKING:
    from excavator_control.core.compliance import ComplianceParams

    from .experiments import Setup

__all__ = [
    "MACHINE_VARIANTS",
    "machine_variant",
    "paper_class_candidate",
    "PAPER_CLASS_FRICTION_SCALE",
]

#: names :func:`machine_variant` knows
MACHINE_VARIANTS = ("default", "deep", "mass1.5", "friction0.7", "fn0.8", "fn1.2")


def machine_variant(setup: Setup, name: str) -> Setup:
    """The setup of a machine variant (plant and model changed alike where it says so)."""
    p, m = setup.plant, setup.model
    if name == "default":
        return setup
    if name == "deep":
        path = config_dir() / "trajectories" / "excavation_deep.yaml"
        return replace(setup, excavation=load_trajectory(path))
    if name == "mass1.5":
        # mass_scale is applied to the ArmParams at load time: scale those (plant and model;
        # the cache is made from the model, so it is re-cached). The springs follow the masses
        # (K from M_jj and f_n) unless the compliance is given as stiffness and damping.
        return replace(
            setup, plant_arm=setup.plant_arm.scaled(1.5), model_arm=setup.model_arm.scaled(1.5)
        )
    if name == "friction0.7":
        f = p.friction
        pf = replace(
            f,
            viscous_nm_s_rad=triple(0.7 * v for v in f.viscous_nm_s_rad),
            coulomb_nm=triple(0.7 * v for v in f.coulomb_nm),
            static_nm=triple(0.7 * v for v in f.static_nm),
        )
        return replace(
            setup, plant=replace(p, friction=pf),
            model=m.with_(viscous_nm_s_rad=triple(0.7 * v for v in m.viscous_nm_s_rad)),
        )
    if name.startswith("fn"):
        k = float(name[2:])
        return replace(
            setup,
            plant=replace(p, compliance=_scale_fn(p.compliance, k)),
            model=m.with_(compliance=_scale_fn(m.compliance, k)),
        )
    raise ValueError(f"unknown machine variant {name!r}; known: {list(MACHINE_VARIANTS)}")


def _scale_fn(c: ComplianceParams, k: float) -> ComplianceParams:
    """Compliance with natural frequencies x k (stiffness x k^2), damping ratios kept."""
    return replace(c, natural_frequency_hz=triple(k * f for f in c.natural_frequency_hz))




#: the viscous-friction scale of :func:`paper_class_candidate` over config/plant.yaml's
PAPER_CLASS_FRICTION_SCALE = 1.6


def paper_class_candidate(setup: Setup) -> Setup:
    """The candidate machine of the paper's class (docs/model.md, "The flow observer and the
    paper's mechanism"): the hardware interface's flow observers on, and the plant's and the
    model's viscous friction x :data:`PAPER_CLASS_FRICTION_SCALE` (b ~ 54 M_jj). Not the default
    yet: E1-E5 have not been rerun on it."""
    k = PAPER_CLASS_FRICTION_SCALE
    p, m = setup.plant, setup.model
    f = p.friction
    return replace(
        setup,
        hardware=replace(setup.hardware, flow_observer=True),
        plant=replace(
            p, friction=replace(f, viscous_nm_s_rad=triple(k * v for v in f.viscous_nm_s_rad))
        ),
        model=m.with_(viscous_nm_s_rad=triple(k * v for v in m.viscous_nm_s_rad)),
    )
