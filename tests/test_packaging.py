"""Packaging: package.xml, setup.py/setup.cfg, console scripts, the venv layout and colcon.

colcon's crawler stops descending at the first package it finds, so the nested
src/excavator_msgs is found only through one of the mechanisms README.md documents (a link
ws/src/excavator_msgs, or colcon_defaults.yaml in the directory colcon runs in). Both are tested
here, and a real `colcon build` of a workspace holding the repo (excavator_osc on top of the
set-up's colcon build of excavator_msgs; the whole workspace from its sources on request).
"""

import configparser
import importlib
import importlib.util
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
VENV = REPO_ROOT / ".venv"
PKG = "excavator_osc"

EXPECTED_SCRIPTS = {
    "valve_sim": "excavator_sim.nodes.valve_sim:main",
    "hardware_interface": "excavator_control.nodes.hardware_interface:main",
    "osc_controller": "excavator_control.nodes.osc_controller:main",
    "compensation_cacher": "excavator_control.nodes.compensation_cacher:main",
    "recorder": "excavator_control.nodes.recorder:main",
    "replay": "excavator_control.nodes.replay:main",
    "excavator_launch": "excavator_control.tools.launch:main",
    "excavator_analyze": "excavator_control.tools.analyze:main",
    "excavator_identify": "excavator_control.tools.identify:main",
    "excavator_experiments": "excavator_sim.tools.experiments:main",
    "excavator_main_job": "excavator_control.tools.main_job:main",
    "excavator_goal": "excavator_control.tools.goal:main",
    "excavator_reset": "excavator_control.tools.reset:main",
    "excavator_resimulate": "excavator_control.tools.resimulate:main",
    "excavator_conformance": "excavator_control.tools.conformance:main",
    "excavator_bag_repair": "excavator_control.tools.bag_repair:main",
}


def setup_kwargs() -> dict:
    """The keyword arguments setup.py passes to setup(), without running setuptools."""
    import setuptools

    captured: dict = {}
    real_setup = setuptools.setup
    cwd = os.getcwd()
    setuptools.setup = lambda **kw: captured.update(kw)
    try:
        os.chdir(REPO_ROOT)
        code = compile((REPO_ROOT / "setup.py").read_text(), str(REPO_ROOT / "setup.py"), "exec")
        exec(code, {"__name__": "__main__", "__file__": str(REPO_ROOT / "setup.py")})
    finally:
        setuptools.setup = real_setup
        os.chdir(cwd)
    return captured


def _packages_on_disk() -> set[str]:
    """Regular packages (every level with __init__.py) under src/excavator_{control,sim}."""
    src = REPO_ROOT / "src"
    found = set()
    for top in ("excavator_control", "excavator_sim"):
        for init in (src / top).rglob("__init__.py"):
            parts = init.parent.relative_to(src).parts
            if all(
                (src.joinpath(*parts[:i]) / "__init__.py").is_file() for i in range(1, len(parts))
            ):
                found.add(".".join(parts))
    return found


def console_scripts() -> dict[str, str]:
    out = {}
    for line in setup_kwargs()["entry_points"]["console_scripts"]:
        name, target = (s.strip() for s in line.split("="))
        out[name] = target
    return out


# --- package.xml, setup.py, setup.cfg ---------------------------------------------------------


@pytest.mark.parametrize("path", ["package.xml", "src/excavator_msgs/package.xml"])
def test_package_xml_validates(path):
    from catkin_pkg.package import parse_package

    pkg = parse_package(str(REPO_ROOT / path))  # validates (raises InvalidPackage)
    pkg.validate()
    assert pkg.package_format == 3
    for person in pkg.maintainers:
        assert person.email and "@" in person.email


def test_root_package_xml_contents():
    from catkin_pkg.package import parse_package

    pkg = parse_package(str(REPO_ROOT / "package.xml"))
    assert pkg.name == PKG
    assert pkg.get_build_type() == "ament_python"
    run_deps = {d.name for d in pkg.exec_depends}
    for dep in [
        "rclpy",
        "std_msgs",
        "sensor_msgs",
        "diagnostic_msgs",
        "rosgraph_msgs",
        "std_srvs",
        "excavator_msgs",
        "python3-numpy",
        "python3-scipy",
        "python3-yaml",
    ]:
        assert dep in run_deps, dep
    # colcon orders the build by these: excavator_msgs must come first.
    assert "excavator_msgs" in {d.name for d in pkg.build_depends}


def test_setup_cfg_script_dirs():
    cfg = configparser.ConfigParser()
    cfg.read(REPO_ROOT / "setup.cfg")
    assert cfg.get("develop", "script_dir") == f"$base/lib/{PKG}"
    assert cfg.get("install", "install_scripts") == f"$base/lib/{PKG}"


def test_setup_py_layout():
    kw = setup_kwargs()
    assert kw["name"] == PKG
    assert kw["package_dir"] == {"": "src"}
    packages = set(kw["packages"])
    # Every regular package under src/excavator_control and src/excavator_sim, nothing else
    # (excavator_msgs is the ament_cmake package's; it must not be shadowed by this one).
    assert packages == _packages_on_disk()
    assert all(p.split(".")[0] in {"excavator_control", "excavator_sim"} for p in packages)
    data = {dest: srcs for dest, srcs in kw["data_files"]}
    assert data["share/ament_index/resource_index/packages"] == [f"resource/{PKG}"]
    assert (REPO_ROOT / "resource" / PKG).is_file()
    assert data[f"share/{PKG}"] == ["package.xml"]
    for sub in ("config", "config/trajectories", "urdf", "launch"):
        assert f"share/{PKG}/{sub}" in data
        for src in data[f"share/{PKG}/{sub}"]:
            assert (REPO_ROOT / src).is_file(), src
    for yaml_file in (REPO_ROOT / "config").glob("*.yaml"):
        assert str(yaml_file.relative_to(REPO_ROOT)) in data[f"share/{PKG}/config"]
    # PEP 561 marker, installed with each package (wheel, colcon install)
    for top in ("excavator_control", "excavator_sim"):
        assert kw["package_data"][top] == ["py.typed"]
        assert (REPO_ROOT / "src" / top / "py.typed").is_file()


def test_console_scripts_declared():
    # the nodes and tools the README documents are all declared (others may be added)
    declared = console_scripts()
    missing = {k: v for k, v in EXPECTED_SCRIPTS.items() if declared.get(k) != v}
    assert not missing, f"not declared (or pointing elsewhere) in setup.py: {missing}"


def test_console_script_modules_import():
    """Every declared entry point's module imports and has its function."""
    for name, target in sorted(console_scripts().items()):
        module_name, func = target.split(":")
        module = importlib.import_module(module_name)
        assert callable(getattr(module, func, None)), f"{name} = {target}: no callable {func}"


# --- the pip (venv) layout made by scripts/setup.sh -------------------------------------------

needs_venv = pytest.mark.skipif(
    Path(sys.prefix).resolve() != VENV.resolve(), reason="not running from the repo's .venv"
)


@needs_venv
def test_venv_console_scripts_and_ros_layout():
    for name in EXPECTED_SCRIPTS:
        exe = VENV / "bin" / name
        assert exe.is_file() and os.access(exe, os.X_OK), exe
        ros_exe = VENV / "lib" / PKG / name
        assert ros_exe.resolve() == exe.resolve(), ros_exe


@needs_venv
def test_venv_ament_index():
    from ament_index_python.packages import get_package_share_directory

    env = {"AMENT_PREFIX_PATH": str(VENV)}
    with pytest.MonkeyPatch.context() as mp:
        for k, v in env.items():
            mp.setenv(k, v)
        share = Path(get_package_share_directory(PKG))
        assert (share / "package.xml").is_file()
        for yaml_file in (REPO_ROOT / "config").glob("*.yaml"):
            assert (share / "config" / yaml_file.name).is_file(), (
                f"{yaml_file.name} not in the venv's share/{PKG}: re-run scripts/setup.sh"
            )
        assert (Path(get_package_share_directory("excavator_msgs")) / "package.xml").is_file()


# --- colcon -----------------------------------------------------------------------------------


def _colcon() -> str:
    exe = Path(sys.executable).parent / "colcon"
    found = str(exe) if exe.exists() else shutil.which("colcon")
    if not found:
        pytest.skip("colcon not installed")
    return found


def _ros_env(tmp_path: Path) -> dict:
    """The environment of a user who sourced scripts/env.sh; no user colcon config."""
    env = dict(os.environ)
    prefix = str(Path(sys.prefix))
    env.update(
        AMENT_PREFIX_PATH=prefix,
        CMAKE_PREFIX_PATH=prefix,
        VIRTUAL_ENV=prefix,
        PATH=str(Path(sys.executable).parent) + os.pathsep + env.get("PATH", ""),
        COLCON_HOME=str(tmp_path / "colcon_home"),
        PYTHONDONTWRITEBYTECODE="1",
    )
    for k in ("COLCON_DEFAULTS_FILE", "PYTHONPATH", "_ROS_WHEELS_BOOTSTRAP_COMPLETE"):
        env.pop(k, None)
    return env


def _workspace(tmp_path: Path, link_msgs: bool, defaults: bool) -> Path:
    """ws/src/excavator_osc -> the repo, plus optionally the two ways to find excavator_msgs."""
    ws = tmp_path / "ws"
    (ws / "src").mkdir(parents=True)
    (ws / "src" / PKG).symlink_to(REPO_ROOT, target_is_directory=True)
    if link_msgs:
        (ws / "src" / "excavator_msgs").symlink_to(REPO_ROOT / "src" / "excavator_msgs")
    if defaults:
        shutil.copy(REPO_ROOT / "colcon_defaults.yaml", ws / "colcon_defaults.yaml")
    return ws


def _colcon_list(cwd: Path, tmp_path: Path) -> dict[str, str]:
    proc = subprocess.run(
        [_colcon(), "--log-base", os.devnull, "list"],
        cwd=cwd,
        env=_ros_env(tmp_path),
        capture_output=True,
        text=True,
        timeout=120,
        stdin=subprocess.DEVNULL,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    found = {}
    for line in proc.stdout.splitlines():
        name, path, build_type = line.split("\t")
        found[name] = build_type
    return found


@pytest.mark.parametrize(
    "link_msgs, defaults",
    [(True, False), (False, True)],
    ids=["ws-link-excavator_msgs", "ws-colcon_defaults.yaml"],
)
def test_colcon_list_workspace(tmp_path, link_msgs, defaults):
    found = _colcon_list(_workspace(tmp_path, link_msgs, defaults), tmp_path)
    assert found == {"excavator_msgs": "(ros.ament_cmake)", PKG: "(ros.ament_python)"}


def test_colcon_list_in_repo_root(tmp_path):
    """Running colcon in the repo itself: its colcon_defaults.yaml adds the nested package."""
    repo = tmp_path / "repo"
    repo.symlink_to(REPO_ROOT, target_is_directory=True)
    found = _colcon_list(repo, tmp_path)
    assert found == {"excavator_msgs": "(ros.ament_cmake)", PKG: "(ros.ament_python)"}


def _check_osc_install(install: Path) -> None:
    """What a colcon build of excavator_osc installs: the executables where ``ros2 run``
    looks, the ament index entry, package.xml and every config file (YAML, the DDS profile)."""
    for name in EXPECTED_SCRIPTS:
        exe = install / PKG / "lib" / PKG / name
        assert exe.is_file() and os.access(exe, os.X_OK), exe
    index = "share/ament_index/resource_index/packages"
    assert (install / PKG / index / PKG).is_file()
    assert (install / PKG / "share" / PKG / "package.xml").is_file()
    config = [*(REPO_ROOT / "config").glob("*.yaml"), *(REPO_ROOT / "config").glob("*.xml")]
    assert REPO_ROOT / "config" / "fastdds.xml" in config
    for f in config:
        assert (install / PKG / "share" / PKG / "config" / f.name).is_file(), f.name


def _check_msgs_import(prefix: Path, env: dict) -> None:
    """The interface package imports from ``prefix`` and its messages round-trip."""
    site = prefix / "lib" / f"python{sys.version_info[0]}.{sys.version_info[1]}" / "site-packages"
    env = dict(env, PYTHONPATH=str(site), LD_LIBRARY_PATH=str(prefix / "lib"))
    code = (
        "import excavator_msgs, sys\n"
        "from excavator_msgs.msg import ValveCommand\n"
        "from rclpy.serialization import serialize_message, deserialize_message\n"
        "m = ValveCommand(joint_names=['boom'], spool=[0.25])\n"
        "assert deserialize_message(serialize_message(m), ValveCommand) == m\n"
        "print(excavator_msgs.__file__)\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.strip().startswith(str(site)), proc.stdout


def _colcon_build(ws: Path, env: dict, *args: str, timeout: float) -> None:
    proc = subprocess.run(
        [_colcon(), "build", "--event-handlers", "console_direct-", "desktop_notification-",
         *args],
        cwd=ws,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
        stdin=subprocess.DEVNULL,
    )
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-6000:]


@pytest.mark.colcon
@pytest.mark.timeout(300)
def test_colcon_build(tmp_path):
    """The workspace a user builds with colcon (ws/src holding the repo and the nested
    interface package). excavator_msgs, whose build takes ~40 s of both cores, was built by
    colcon in this very set-up (scripts/setup.sh: ``colcon build`` of it, merged into the venv
    prefix; a fresh clone builds it from its sources every time): here colcon orders the two
    packages, builds excavator_osc on top of that build, and both work from their prefixes.
    The whole workspace from its sources in one command: test_colcon_build_from_sources."""
    ws = _workspace(tmp_path, link_msgs=True, defaults=False)
    env = _ros_env(tmp_path)
    # the set-up's build is colcon's (its package marker, and what it installed is there)
    prefix = Path(sys.prefix)
    assert (prefix / "share" / "colcon-core" / "packages" / "excavator_msgs").is_file(), (
        "excavator_msgs in the venv was not built by colcon: re-run scripts/setup.sh")
    manifest = prefix / ".setup" / "msgs.install_manifest"
    if manifest.is_file():  # (absent when the suite runs from another prefix)
        installed = manifest.read_text().split()
        assert installed and all(Path(f).exists() for f in installed), manifest
    # colcon's order: the interfaces first
    proc = subprocess.run(
        [_colcon(), "--log-base", os.devnull, "list", "--topological-order", "--names-only"],
        cwd=ws, env=env, capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.split() == ["excavator_msgs", PKG], proc.stdout
    _colcon_build(ws, env, "--packages-skip", "excavator_msgs", timeout=240)
    _check_osc_install(ws / "install")
    assert not (ws / "install" / "excavator_msgs").exists()
    _check_msgs_import(prefix, env)


@pytest.mark.colcon
@pytest.mark.timeout(600)
def test_colcon_build_from_sources(tmp_path):
    """``colcon build`` of the whole workspace from its sources, the interface package too
    (~45 s alone on two cores, ~80 s beside the other tests). Opt-in (EXCAVATOR_FULL_BUILD=1):
    the default suite has the set-up's colcon build of excavator_msgs instead
    (test_colcon_build)."""
    if os.environ.get("EXCAVATOR_FULL_BUILD") != "1":
        pytest.skip("the from-sources colcon build is opt-in: EXCAVATOR_FULL_BUILD=1")
    ws = _workspace(tmp_path, link_msgs=True, defaults=False)
    env = _ros_env(tmp_path)
    _colcon_build(ws, env, timeout=540)
    install = ws / "install"
    _check_osc_install(install)
    index = "share/ament_index/resource_index/packages"
    assert (install / "excavator_msgs" / index / "excavator_msgs").is_file()
    # the colcon-built interface package imports and works from its own prefix
    _check_msgs_import(install / "excavator_msgs", env)


def test_readme_layout_names_every_module() -> None:
    """README's layout table names every module under src/ (by file name, its backticked
    stem, or a backticked glob such as ``bag_*.py``), so a newcomer finds each part from it."""
    import fnmatch
    import re

    text = (REPO_ROOT / "README.md").read_text()
    layout = text[text.index("## Layout") : text.index("## Dependencies and why")]
    globs = re.findall(r"`([^`]*\*[^`]*)`", layout)
    missing = []
    for p in sorted((REPO_ROOT / "src").rglob("*.py")):
        if p.name in ("__init__.py", "__main__.py"):
            continue
        named = p.name in layout or f"`{p.stem}`" in layout
        if named or any(fnmatch.fnmatch(p.name, g) for g in globs):
            continue
        missing.append(str(p.relative_to(REPO_ROOT)))
    assert not missing, f"README 'Layout' does not name: {missing}"
