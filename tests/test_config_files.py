"""The shipped YAML files match their dataclasses key for key, bad files are refused with a
ConfigError naming the file and the dotted key, and the URDF is in sync with machine.yaml."""

from __future__ import annotations

import dataclasses
import re
import shutil
import types
import typing
from pathlib import Path

import pytest
import yaml

from excavator_control.core.arm import ArmParams, load_arm_params, urdf_from_params
from excavator_control.core.config import ConfigError
from excavator_control.core.model import ModelParams, load_model_params
from excavator_sim.core.plant import PlantParams, load_plant_params

# file -> (top-level key, dataclass, loader)
FILES = {
    "machine.yaml": ("arm", ArmParams, load_arm_params),
    "plant.yaml": ("plant", PlantParams, load_plant_params),
    "model.yaml": ("model", ModelParams, load_model_params),
}


def _dataclass_in(tp) -> type | None:
    """The dataclass a field holds (directly or as Optional[...]), else None."""
    if dataclasses.is_dataclass(tp):
        return tp
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        for a in typing.get_args(tp):
            if dataclasses.is_dataclass(a):
                return a
    return None


def _optional_none(f: dataclasses.Field) -> bool:
    """An optional sub-section left out of a file means None (e.g. friction.cylinder)."""
    return f.default is None


def _walk(cls: type, data: dict, path: str) -> list[str]:
    """Compare YAML keys with dataclass fields at every level; return the paths visited."""
    assert isinstance(data, dict), f"{path}: expected a mapping"
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = set(data) - set(fields)
    assert not unknown, f"{path}: YAML keys without a field in {cls.__name__}: {sorted(unknown)}"
    absent = {n for n in set(fields) - set(data) if not _optional_none(fields[n])}
    assert not absent, f"{path}: fields of {cls.__name__} missing from the file: {sorted(absent)}"
    visited = [path]
    for name, value in data.items():
        sub = _dataclass_in(hints[name])
        if sub is not None and value is not None:
            visited += _walk(sub, value, f"{path}.{name}")
        else:
            assert not isinstance(value, dict) or typing.get_origin(hints[name]) is dict, (
                f"{path}.{name}: a mapping where {hints[name]} is expected"
            )
    return visited


@pytest.fixture()
def cfg_copy(tmp_path, repo_root) -> Path:
    """A copy of config/*.yaml (plant and model name machine.yaml relative to themselves)."""
    for f in (repo_root / "config").glob("*.yaml"):
        shutil.copy(f, tmp_path / f.name)
    return tmp_path


def _edit(path: Path, pattern: str, repl, count: int = 1) -> None:
    text = path.read_text(encoding="utf-8")
    new, n = re.subn(pattern, repl, text, flags=re.MULTILINE)
    assert n == count, f"pattern {pattern!r} matched {n} times in {path.name}"
    path.write_text(new, encoding="utf-8")


# ----------------------------------------------------------------------------- shipped files
@pytest.mark.parametrize("name", sorted(FILES))
def test_shipped_file_loads(repo_root, name):
    _, cls, loader = FILES[name]
    out = loader(repo_root / "config" / name)
    obj = out[0] if isinstance(out, tuple) else out
    assert isinstance(obj, cls)


@pytest.mark.parametrize("name", sorted(FILES))
def test_yaml_keys_and_dataclass_fields_match_at_every_level(repo_root, name):
    top, cls, _ = FILES[name]
    data = yaml.safe_load((repo_root / "config" / name).read_text(encoding="utf-8"))
    assert set(data) == {top}, f"{name}: top level must be exactly '{top}'"
    visited = _walk(cls, data[top], top)
    if name == "plant.yaml":  # the nested sections really were compared
        assert {
            "plant.valve",
            "plant.hydraulics",
            "plant.friction",
            "plant.compliance",
            "plant.sensors",
        } <= set(visited)
    if name == "model.yaml":
        assert "model.compliance" in visited


def test_plant_and_model_name_the_same_machine(repo_root):
    pp, parm = load_plant_params(repo_root / "config" / "plant.yaml")
    mp, marm = load_model_params(repo_root / "config" / "model.yaml")
    machine = load_arm_params(repo_root / "config" / "machine.yaml")
    assert parm == machine.scaled(pp.mass_scale)
    assert marm == machine.scaled(mp.mass_scale)


def test_urdf_in_sync_with_machine_yaml(repo_root):
    """urdf/excavator_arm.urdf is generated (`python -m excavator_control.core.arm`)."""
    expected = urdf_from_params(load_arm_params(repo_root / "config" / "machine.yaml"))
    path = repo_root / "urdf" / "excavator_arm.urdf"
    assert path.is_file(), (
        "urdf/excavator_arm.urdf missing: run python -m excavator_control.core.arm"
    )
    assert path.read_text(encoding="utf-8") == expected, (
        "urdf/excavator_arm.urdf is stale: run python -m excavator_control.core.arm"
    )


def test_generated_urdf_follows_the_parameters(repo_root):
    p = load_arm_params(repo_root / "config" / "machine.yaml")
    p2 = dataclasses.replace(p, link_mass_kg=(1.0, 2.0, 3.0))
    assert urdf_from_params(p2) != urdf_from_params(p)
    assert '<mass value="2.0"/>' in urdf_from_params(p2)
    assert '<mass value="3.0"/>' in urdf_from_params(p.scaled(3.0 / p.link_mass_kg[2]))


# ----------------------------------------------------------------------------- bad files
def _load(cfg: Path, name: str):
    return FILES[name][2](cfg / name)


def _assert_names(err: ConfigError, path: Path, key: str) -> None:
    assert err.file == str(path)
    assert err.key == key
    s = str(err)
    assert str(path) in s and key.split(".")[-1].split("[")[0] in s


TYPOS = [
    ("machine.yaml", r"^  link_mass_kg:", "  link_masses_kg:", "arm.link_masses_kg"),
    ("plant.yaml", r"^    moment_arm_m:", "    moment_arms_m:", "plant.hydraulics.moment_arms_m"),
    ("plant.yaml", r"^  step_s:", "  step_size_s:", "plant.step_size_s"),
    ("plant.yaml", r"^    seed:", "    sead:", "plant.sensors.sead"),
    ("model.yaml", r"^  viscous_nm_s_rad:", "  viscous_nm_s_rads:", "model.viscous_nm_s_rads"),
    (
        "model.yaml",
        r"^    damping_ratio:",
        "    damping_ratios:",
        "model.compliance.damping_ratios",
    ),
]


@pytest.mark.parametrize("name, pattern, repl, key", TYPOS)
def test_typo_key_rejected_naming_file_and_key(cfg_copy, name, pattern, repl, key):
    _edit(cfg_copy / name, pattern, repl)
    with pytest.raises(ConfigError, match="unknown key") as ei:
        _load(cfg_copy, name)
    _assert_names(ei.value, cfg_copy / name, key)


MISSING = [
    ("machine.yaml", r"^  link_inertia_com_kgm2:.*\n", "arm.link_inertia_com_kgm2"),
    ("plant.yaml", r"^    flow_gain_rad_s:.*\n", "plant.valve.flow_gain_rad_s"),
    ("plant.yaml", r"^  initial_joint_deg:.*\n", "plant.initial_joint_deg"),
    ("model.yaml", r"^  actuator_inertia_kgm2:.*\n", "model.actuator_inertia_kgm2"),
    ("model.yaml", r"^    enabled:.*\n", "model.compliance.enabled"),
]


@pytest.mark.parametrize("name, pattern, key", MISSING)
def test_missing_key_rejected_naming_file_and_key(cfg_copy, name, pattern, key):
    _edit(cfg_copy / name, pattern, "")
    with pytest.raises(ConfigError, match="missing required key") as ei:
        _load(cfg_copy, name)
    _assert_names(ei.value, cfg_copy / name, key)


def _drop_last(m: re.Match) -> str:
    values = yaml.safe_load(m.group(2))
    return f"{m.group(1)}{yaml.safe_dump(values[:-1], default_flow_style=True).strip()}"


WRONG_LENGTH = [
    ("machine.yaml", r"^(  link_mass_kg: )(\[[^\]]*\])", "arm.link_mass_kg"),
    ("machine.yaml", r"^(  joint_lower_deg: )(\[[^\]]*\])", "arm.joint_lower_deg"),
    (
        "plant.yaml",
        r"^(    oil_stiffness_nm_rad: )(\[[^\]]*\])",
        "plant.hydraulics.oil_stiffness_nm_rad",
    ),
    ("plant.yaml", r"^(    encoder_sign: )(\[[^\]]*\])", "plant.sensors.encoder_sign"),
    ("model.yaml", r"^(  viscous_nm_s_rad: )(\[[^\]]*\])", "model.viscous_nm_s_rad"),
]


@pytest.mark.parametrize("name, pattern, key", WRONG_LENGTH)
def test_wrong_length_list_rejected_naming_file_and_key(cfg_copy, name, pattern, key):
    _edit(cfg_copy / name, pattern, _drop_last)
    match = r"expected a list of 3 (numbers|integers), got 2 values"
    with pytest.raises(ConfigError, match=match) as ei:
        _load(cfg_copy, name)
    _assert_names(ei.value, cfg_copy / name, key)


def test_wrong_inner_length_names_the_index(cfg_copy):
    _edit(cfg_copy / "machine.yaml", r"\[0\.169, 0\.170\]", "[0.169]")
    with pytest.raises(ConfigError, match="expected a list of 2") as ei:
        _load(cfg_copy, "machine.yaml")
    assert ei.value.key == "arm.link_com_m[1]"


@pytest.mark.parametrize(
    "name, pattern, repl, key, match",
    [
        (
            "machine.yaml",
            r"^  gravity_m_s2: .*$",
            "  gravity_m_s2: lots",
            "arm.gravity_m_s2",
            "expected a number",
        ),
        (
            "plant.yaml",
            r"^    enabled: .*$",
            "    enabled: 1",
            "plant.compliance.enabled",
            "true or false",
        ),
        ("plant.yaml", r"^    seed: .*$", "    seed: 1.5", "plant.sensors.seed", "integer"),
        (
            "model.yaml",
            r"^  friction_scale: .*$",
            "  friction_scale: .nan",
            "model.friction_scale",
            "finite",
        ),
        (
            "plant.yaml",
            r"^  valve:.*\n(    .*\n)+",
            "  valve: 3\n",
            "plant.valve",
            "expected a mapping",
        ),
    ],
)
def test_wrong_type_rejected_naming_file_and_key(cfg_copy, name, pattern, repl, key, match):
    _edit(cfg_copy / name, pattern, repl)
    with pytest.raises(ConfigError, match=match) as ei:
        _load(cfg_copy, name)
    _assert_names(ei.value, cfg_copy / name, key)


def test_invalid_value_rejected_naming_file_and_section(cfg_copy):
    _edit(cfg_copy / "machine.yaml", r"^  link_mass_kg: \[", "  link_mass_kg: [-1.0, ")
    _edit(cfg_copy / "machine.yaml", r"^(  link_mass_kg: \[-1\.0, )[^,]*, ", r"\1")
    with pytest.raises(ConfigError, match="link_mass_kg") as ei:
        _load(cfg_copy, "machine.yaml")
    assert ei.value.file == str(cfg_copy / "machine.yaml")
    assert ei.value.key == "arm.link_mass_kg"  # the field the validation message names


def test_error_in_the_named_machine_file_names_that_file(cfg_copy):
    """plant.yaml is fine but the machine.yaml it points to is not: the error names machine.yaml."""
    _edit(cfg_copy / "machine.yaml", r"^  link_mass_kg:", "  link_masses_kg:")
    with pytest.raises(ConfigError) as ei:
        _load(cfg_copy, "plant.yaml")
    assert ei.value.file == str(cfg_copy / "machine.yaml")
    assert ei.value.key == "arm.link_masses_kg"


def test_unknown_top_level_key_rejected(cfg_copy):
    for name in FILES:
        p = cfg_copy / name
        p.write_text(p.read_text(encoding="utf-8") + "\nextra_section: 1\n", encoding="utf-8")
        with pytest.raises(ConfigError) as ei:
            _load(cfg_copy, name)
        assert ei.value.file == str(p)
        assert "extra_section" in str(ei.value)


def test_missing_file_and_bad_yaml(cfg_copy):
    with pytest.raises(ConfigError, match="cannot read") as ei:
        load_arm_params(cfg_copy / "nope.yaml")
    assert ei.value.file == str(cfg_copy / "nope.yaml")
    (cfg_copy / "machine.yaml").write_text("arm: [unclosed\n", encoding="utf-8")
    with pytest.raises(ConfigError, match="invalid YAML"):
        load_arm_params(cfg_copy / "machine.yaml")


# ----------------------------------------------------------------------------- the cache spec
#: controller hash of the shipped configs (3 Hz, zeta 0.7, 500 Hz, settle 1 s, step 0.5 ms,
#: compliant, elbow down, model.yaml): the same before and after CacheSpec became the one
#: definition; a change here makes every existing table unfindable.
SHIPPED_CONTROLLER_HASH = "23f25d30f6836332c51b43d3f608a00c046bb448b5ac0cabc3455c93ceaad905"


def test_one_cache_spec_for_cacher_controller_main_job_and_hash(repo_root):
    from excavator_control.core.cacher import (
        DEFAULT_CACHE_SPEC,
        CacherParams,
        CacheSpec,
        controller_description,
    )
    from excavator_control.core.config import from_mapping
    from excavator_control.core.params_file import load_node_params
    from excavator_control.core.table import dict_hash
    from excavator_control.nodes.osc_controller import OscControllerParams
    from excavator_control.tools import main_job

    cfg = repo_root / "config"
    (cacher,) = load_node_params(cfg / "compensation_cacher.yaml", "/compensation_cacher",
                                 (CacherParams,))
    fields = {f.name for f in dataclasses.fields(OscControllerParams)}
    ctl = from_mapping(  # the file may also hold other dataclasses' keys (e.g. real-time ones)
        OscControllerParams,
        {k: v for k, v in main_job._controller_params().items() if k in fields},
        file="osc_controller.yaml", complete=True,
    )
    job = main_job._cache_spec(main_job._controller_params())
    specs = {
        "CacheSpec()": DEFAULT_CACHE_SPEC,
        "CacherParams()": CacherParams().spec(),
        "OscControllerParams()": OscControllerParams().cache_spec,
        "compensation_cacher.yaml": cacher.spec(),
        "osc_controller.yaml": ctl.cache_spec,
        "main_job": job,
    }
    assert len(set(specs.values())) == 1, specs
    model, _ = load_model_params(cfg / "model.yaml")
    assert dict_hash(controller_description(job, model)) == SHIPPED_CONTROLLER_HASH
    # the main job follows the controller's elbow (it used to drop it) and its cache_* keys
    p = dict(main_job._controller_params(), elbow="up", cache_natural_frequency_hz=12.0)
    spec = main_job._cache_spec(p)
    assert spec.elbow == "up" and spec.gains.natural_frequency_hz == (12.0,) * 3
    assert spec == CacheSpec.from_settings(spec.settings())
    # the cacher the main job starts gets exactly that controller
    args = main_job.cacher_overrides()
    got = dict(a.split(":=", 1) for a in args[1::2])
    assert set(got) == set(CacheSpec.SETTINGS) and got["elbow"] == "down", got
    with pytest.raises(ValueError, match="settle_s"):
        CacheSpec(settle_s=float("nan"))
    with pytest.raises(ValueError, match="damping_ratio"):
        CacheSpec.from_settings({**DEFAULT_CACHE_SPEC.settings(), "damping_ratio": 0.0})
