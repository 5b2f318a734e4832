"""The launcher's modules one by one (excavator_control.tools.launch.*).

tests/test_launch.py tests the launcher as a whole (through the package's names and the CLI);
this file tests each role's module alone: the substitution grammar, the frontend (groups),
evaluation (equals, group scoping), the ament look-ups through ament_index_python, and the
supervisor's API for a program that runs the graph itself (start in the background, see a
node's death, stop).
"""

from __future__ import annotations

import io
import os
import signal
import sys
import textwrap
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / "src"
if str(SRC) not in sys.path:
    sys.path.insert(0, str(SRC))

from excavator_control.tools.launch import ament, evaluation, frontend, substitutions  # noqa: E402
from excavator_control.tools.launch import supervisor as sup  # noqa: E402
from excavator_control.tools.launch.errors import LaunchFileError, SubstitutionSyntaxError  # noqa: E402


def write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(textwrap.dedent(text).lstrip("\n"))
    return path


def prefix_with(root: Path, pkg: str, exes: dict[str, str]) -> Path:
    (root / "share" / "ament_index" / "resource_index" / "packages").mkdir(parents=True)
    (root / "share" / "ament_index" / "resource_index" / "packages" / pkg).write_text("")
    for name, text in exes.items():
        exe = root / "lib" / pkg / name
        exe.parent.mkdir(parents=True, exist_ok=True)
        exe.write_text(text)
        exe.chmod(0o755)
    return root


# -- substitutions ------------------------------------------------------------------------


def test_substitutions_equals_and_not_equals_take_two_arguments():
    parts = substitutions.parse_substitutions("$(equals $(var driver) sim)")
    (sub,) = parts
    assert sub.kind == "equals" and len(sub.args) == 2
    assert sub.args[0][0].kind == "var" and sub.args[1] == ("sim",)
    assert substitutions.parse_substitutions("$(not-equals a 'b c')")[0].args[1] == ("b c",)
    with pytest.raises(SubstitutionSyntaxError, match="expects 2 argument"):
        substitutions.parse_substitutions("$(equals a)")
    with pytest.raises(SubstitutionSyntaxError, match="unsupported substitution '\\$\\(and"):
        substitutions.parse_substitutions("$(and a b)")


# -- frontend ------------------------------------------------------------------------------


def test_frontend_group_children_condition_and_arguments_inside(tmp_path):
    f = write(tmp_path / "g.launch.yaml", """
        launch:
          - arg: {name: a, default: '1'}
          - group:
              if: $(var a)
              children:
                - arg: {name: inner, default: x}
                - node: {pkg: p, exec: e, name: n}
    """)
    desc = frontend.load_launch_file(f)
    group = desc.actions[1]
    assert isinstance(group, frontend.GroupAction) and group.scoped
    assert group.condition is not None and group.condition.source == "$(var a)"
    assert [type(a).__name__ for a in group.actions] == ["ArgAction", "NodeAction"]
    assert [a.name for a in desc.arguments] == ["a", "inner"]  # as ros2 launch --show-args


def test_frontend_errors_inside_a_group_name_the_line(tmp_path):
    f = write(tmp_path / "g.launch.yaml", """
        launch:
          - group:
              children:
                - node: {pkg: p, exec: e, cwd: /tmp}
    """)
    with pytest.raises(LaunchFileError, match=r"g.launch.yaml:4: .*'cwd' of <node> is valid ROS 2"):
        frontend.load_launch_file(f)


# -- evaluation ----------------------------------------------------------------------------


@pytest.mark.parametrize("left, right, same", [
    ("sim", "sim", True), ("sim", "external", False), ("True", "1", True), ("false", "0", True),
    ("1.0", "1", True), ("1", "true", True), ("", "", True), ("a", "A", False),
])
def test_equals_follows_launch(left, right, same):
    assert evaluation.equals(left, right) is same


def test_evaluation_group_condition_and_scope(tmp_path):
    prefix = prefix_with(tmp_path / "prefix", "pkg", {"e": "#!/bin/sh\n"})
    f = write(tmp_path / "g.launch.yaml", """
        launch:
          - arg: {name: driver, default: sim}
          - let: {name: where, value: outside}
          - group:
              if: $(equals $(var driver) sim)
              children:
                - let: {name: where, value: inside}
                - node: {pkg: pkg, exec: e, name: in_group, args: $(var where)}
          - group:
              scoped: false
              unless: $(equals $(var driver) sim)
              children:
                - let: {name: where, value: leaked}
          - node: {pkg: pkg, exec: e, name: after, args: $(var where)}
    """)
    desc = frontend.load_launch_file(f)
    index = ament.AmentIndex([prefix])

    def run(**args):
        r = evaluation.evaluate(desc, args, environ={"PATH": ""}, ament=index)
        return {n.label: n.cmd[1] for n in r.nodes}

    assert run() == {"in_group": "inside", "after": "outside"}  # scoped: the let stays inside
    assert run(driver="external") == {"after": "leaked"}  # scoped: false leaks


# -- ament (ament_index_python) ------------------------------------------------------------


def test_ament_index_uses_its_own_prefixes_and_restores_the_environment(tmp_path, monkeypatch):
    first = prefix_with(tmp_path / "a", "pkg", {})
    second = prefix_with(tmp_path / "b", "pkg", {"tool": "#!/bin/sh\n"})
    monkeypatch.setenv("AMENT_PREFIX_PATH", "/elsewhere")
    index = ament.AmentIndex([tmp_path / "missing", first, second])
    assert index.package_prefix("pkg") == first  # first prefix that has it
    assert index.package_share("pkg") == first / "share" / "pkg"
    assert index.package_prefix("nope") is None
    assert index.package_prefix("x") is None  # invalid for ament_index_python: not found
    assert ament.AmentIndex([]).package_prefix("pkg") is None
    assert os.environ["AMENT_PREFIX_PATH"] == "/elsewhere"
    exe, how = ament.find_executable("pkg", "tool", ament.AmentIndex([second]), path="")
    assert exe == second / "lib" / "pkg" / "tool" and "ament index" in how


# -- supervisor ----------------------------------------------------------------------------

CHILD = """\
#!{python}
import signal, sys, time
signal.signal(signal.SIGINT, lambda *a: sys.exit(0))
print("up", flush=True)
if "die" in sys.argv:
    time.sleep(0.3)
    sys.exit(3)
while True:
    time.sleep(0.05)
"""


def _nodes(tmp_path: Path, *modes: str) -> list[evaluation.NodeProcess]:
    prefix = prefix_with(tmp_path / "prefix", "pkg",
                         {"child": CHILD.format(python=sys.executable)})
    body = "launch:\n" + "".join(
        f"  - node: {{pkg: pkg, exec: child, name: n{i}, output: screen, args: '{m}'}}\n"
        for i, m in enumerate(modes))
    desc = frontend.load_launch_file(write(tmp_path / "t.launch.yaml", body))
    index = ament.AmentIndex([prefix])
    return evaluation.evaluate(desc, {}, environ={"PATH": ""}, ament=index).nodes


def _wait(cond, timeout: float = 20.0) -> None:
    end = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < end, "timed out"
        time.sleep(0.02)


def test_supervisor_in_the_background_stops_cleanly(tmp_path):
    out, err = io.StringIO(), io.StringIO()
    s = sup.Supervisor(_nodes(tmp_path, "run", "run"), stdout=out, stderr=err,
                       log_dir=tmp_path / "log")
    try:
        s.start_background()
        _wait(lambda: out.getvalue().count("up") == 2)
        pids = s.pids()
        assert sorted(pids) == ["n0", "n1"] and s.exit_code is None and s.failure is None
        s.stop()
        assert s.wait(20) == 0, err.getvalue()
        assert not s.pids()
    finally:
        s.__exit__(None, None, None)
    assert "all processes stopped cleanly" in err.getvalue()


def test_supervisor_reports_a_node_death_and_stops_the_rest(tmp_path):
    out, err = io.StringIO(), io.StringIO()
    with sup.Supervisor(_nodes(tmp_path, "run", "die"), stdout=out, stderr=err,
                        log_dir=tmp_path / "log") as s:
        assert s.wait(20) == 1, err.getvalue()
        assert s.failure == "n1 exited with code 3"
    assert "exiting with failure: n1 exited with code 3" in err.getvalue()


def test_supervisor_poll_loop_without_threads(tmp_path):
    err = io.StringIO()
    s = sup.Supervisor(_nodes(tmp_path, "run"), stdout=io.StringIO(), stderr=err,
                       log_dir=tmp_path / "log")
    s.start()
    try:
        _wait(lambda: s.poll() is None and "started n0" in err.getvalue())
        s.stop(signal.SIGTERM)
        _wait(lambda: s.poll() is not None)
        assert s.exit_code == 0, err.getvalue()
    finally:
        s._kill_leftovers()


def test_prepare_loads_the_package_launch_file(tmp_path, monkeypatch):
    # the shipped file with driver:=external, no recorder: a Supervisor, nothing started
    monkeypatch.setenv("AMENT_PREFIX_PATH", sys.prefix)
    s = sup.prepare(["driver:=external", "record:=false"], log_dir=tmp_path)
    assert [c.spec.label for c in s.children] == ["driver_wait", "hardware_interface",
                                                  "osc_controller"]
    assert s.exit_code is None and not s.pids()
