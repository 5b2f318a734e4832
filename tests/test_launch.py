"""Tests of excavator_launch: the YAML launch subset, resolution, and process supervision.

Supervision tests run the real launcher as a subprocess against small dummy executables
(Python scripts in a fake ament prefix / on PATH under tmp_path). They wait on files the
dummies write, never on fixed sleeps, and kill every process they started in a finalizer.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Callable
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / "src"
if str(SRC) not in sys.path:
    sys.path.insert(0, str(SRC))

from excavator_control.tools import launch as L  # noqa: E402

PKG = "excavator_osc"
SHIPPED = REPO / "launch" / "excavator.launch.yaml"
CONFIG_FILES = ("valve_sim", "plant", "hardware_interface", "hardware_interface_realtime",
                "osc_controller", "recorder")
NODES = ("valve_sim", "hardware_interface", "osc_controller", "recorder")

TIMEOUT_S = 60.0  # upper bound of every wait for a condition


# --------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------


def wait_for(predicate: Callable[[], object], timeout: float = TIMEOUT_S, what: str = "") -> None:
    """Poll ``predicate`` until true; fail after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout} s waiting for {what or predicate}")
        time.sleep(0.02)


def pid_alive(pid: int) -> bool:
    """True if ``pid`` exists and is not a zombie."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(textwrap.dedent(text).lstrip("\n"))
    return path


def fake_prefix(root: Path, packages: dict[str, dict[str, str]]) -> Path:
    """An ament prefix: ``share/ament_index/.../packages/<pkg>`` + ``lib/<pkg>/<exe>``."""
    index = root / "share" / "ament_index" / "resource_index" / "packages"
    index.mkdir(parents=True, exist_ok=True)
    for pkg, executables in packages.items():
        (index / pkg).write_text("")
        for name, text in executables.items():
            exe = root / "lib" / pkg / name
            exe.parent.mkdir(parents=True, exist_ok=True)
            exe.write_text(text)
            exe.chmod(0o755)
    return root


DUMMY = """\
#!{python}
# Dummy node for excavator_launch tests. Behaviour from the environment (DUMMY_MODE).
import json, os, signal, sys, time
from pathlib import Path

out = Path(os.environ["DUMMY_DIR"])
name = Path(sys.argv[0]).name
for arg in sys.argv[1:]:
    if arg.startswith("__node:="):
        name = arg.split(":=", 1)[1]
mode = os.environ.get("DUMMY_MODE", "normal")


def stop(signum, frame):
    (out / (name + ".stopped")).write_text(signal.Signals(signum).name)
    sys.exit(0)


if mode == "ignore":
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
elif mode == "ignore_int":
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, stop)
else:
    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)

runs = out / (name + ".runs")
count = int(runs.read_text()) + 1 if runs.exists() else 1
runs.write_text(str(count))
keys = ("DUMMY_FOO", "PYTHONUNBUFFERED", "_ROS_WHEELS_BOOTSTRAP_COMPLETE", "AMENT_PREFIX_PATH")
info = {{"pid": os.getpid(), "pgid": os.getpgid(0), "argv": sys.argv, "run": count,
        "env": {{k: os.environ.get(k) for k in keys}}}}
tmp = out / (name + ".started.tmp")
tmp.write_text(json.dumps(info))
tmp.rename(out / (name + ".started"))
print("hello from " + name)
print("to stderr from " + name, file=sys.stderr)

if mode == "chatty":
    for i in range(20000):
        print("line %d %s" % (i, "x" * 100))
    sys.stdout.flush()
    (out / (name + ".chatted")).write_text("done")
elif mode == "exit3":
    deadline = time.monotonic() + 30
    wanted = [w for w in os.environ.get("DUMMY_WAIT_FOR", "").split(",") if w]
    while not all((out / (w + ".started")).exists() for w in wanted):
        if time.monotonic() > deadline:
            sys.exit(99)
        time.sleep(0.01)
    sys.exit(3)
elif mode == "exit_first" and count == 1:
    sys.exit(0)

while True:
    signal.pause()
"""


def dummy_script() -> str:
    return DUMMY.format(python=sys.executable)


class Harness:
    """Runs the launcher against dummies under tmp_path and cleans every process up."""

    def __init__(self, tmp_path: Path) -> None:
        self.tmp = tmp_path
        self.out_dir = tmp_path / "out"
        self.out_dir.mkdir()
        self.bin = tmp_path / "bin"
        self.bin.mkdir()
        self.prefix = tmp_path / "prefix"
        self.launchers: list[subprocess.Popen] = []
        self.output = tmp_path / "launch.out"

    def prefix_exes(self, *names: str, pkg: str = "pkg") -> None:
        fake_prefix(self.prefix, {pkg: {n: dummy_script() for n in names}})

    def path_exe(self, name: str, text: str | None = None) -> Path:
        exe = self.bin / name
        exe.write_text(text if text is not None else dummy_script())
        exe.chmod(0o755)
        return exe

    def env(self, **extra: str) -> dict[str, str]:
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join([str(SRC), env.get("PYTHONPATH", "")]).rstrip(":")
        env["AMENT_PREFIX_PATH"] = str(self.prefix)
        env["PATH"] = os.pathsep.join([str(self.bin), env.get("PATH", "")])
        env["DUMMY_DIR"] = str(self.out_dir)
        env["ROS_LOG_DIR"] = str(self.tmp / "log")
        env.update(extra)
        return env

    def start(self, launch_file: Path, *args: str, **env: str) -> subprocess.Popen:
        with self.output.open("wb") as out:
            proc = subprocess.Popen(
                [sys.executable, "-m", "excavator_control.tools.launch", str(launch_file), *args],
                env=self.env(**env),
                stdout=out,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
            )
        self.launchers.append(proc)
        return proc

    def started(self, name: str) -> dict:
        path = self.out_dir / f"{name}.started"
        wait_for(path.exists, what=f"{name} to start")
        return json.loads(path.read_text())

    def stopped(self, name: str) -> str | None:
        path = self.out_dir / f"{name}.stopped"
        return path.read_text() if path.exists() else None

    def text(self) -> str:
        return self.output.read_text(errors="replace")

    def wait_exit(self, proc: subprocess.Popen, timeout: float = TIMEOUT_S) -> int:
        try:
            return proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            pytest.fail(f"launcher did not exit within {timeout} s; output:\n{self.text()}")

    def cleanup(self) -> None:
        for proc in self.launchers:
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=10)
        for started in self.out_dir.glob("*.started"):
            try:
                pid = json.loads(started.read_text())["pid"]
            except (OSError, ValueError, KeyError):
                continue
            if pid_alive(pid):
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass


@pytest.fixture
def harness(tmp_path: Path):
    h = Harness(tmp_path)
    try:
        yield h
    finally:
        h.cleanup()


def node_yaml(
    name: str,
    exe: str | None = None,
    pkg: str = "pkg",
    mode: str = "normal",
    extra: str = "",
    env: dict[str, str] | None = None,
) -> str:
    """A ``- node:`` element (dummy mode via ``env``); ``extra`` = more attribute lines."""
    entries = "".join(
        f"        - {{name: {k}, value: {v}}}\n"
        for k, v in {"DUMMY_MODE": mode, **(env or {})}.items()
    )
    body = f"""
  - node:
      pkg: {pkg}
      exec: {exe or name}
      name: {name}
      output: screen
      env:
{entries}"""
    return body + textwrap.indent(textwrap.dedent(extra), "      ")


def launch_text(*nodes: str) -> str:
    return "launch:\n" + "".join(nodes)


def load_text(tmp_path: Path, text: str, name: str = "t.launch.yaml") -> L.LaunchDescription:
    return L.load_launch_file(write(tmp_path / name, text))


def parse_error(tmp_path: Path, text: str) -> str:
    path = write(tmp_path / "bad.launch.yaml", text)
    with pytest.raises(L.LaunchFileError) as info:
        L.load_launch_file(path)
    message = str(info.value)
    assert message.startswith(f"{path}:"), message
    return message


# --------------------------------------------------------------------------------------------
# Substitution syntax
# --------------------------------------------------------------------------------------------


def test_substitution_parser_text_nested_quoted_and_escapes():
    S = L.Substitution
    assert L.parse_substitutions("") == ()
    assert L.parse_substitutions("plain $ text (x)") == ("plain $ text (x)",)
    assert L.parse_substitutions("$(var a)/b") == (S("var", (("a",),)), "/b")
    assert L.parse_substitutions("$(env $(var n) 'x y')") == (
        S("env", ((S("var", (("n",),)),), ("x y",))),
    )
    assert L.parse_substitutions('$(env N "a $(var b)")') == (
        S("env", (("N",), ("a ", S("var", (("b",),))))),
    )
    assert L.parse_substitutions(r"\$(var a) \\x") == ("$(var a) \\x",)
    assert L.parse_substitutions("$(dirname)") == (S("dirname", ()),)
    assert L.parse_substitutions("$(env N '')") == (S("env", (("N",), ())),)


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("$(eval 1 + 1)", "unsupported substitution '$(eval"),
        ("$(command ls)", "unsupported substitution '$(command"),
        ("$(anon x)", "unsupported substitution '$(anon"),
        ("$(find-exec ls)", "unsupported substitution '$(find-exec"),
        ("$(var)", "expects 1 or 2 argument(s), got 0"),
        ("$(var a b c)", "expects 1 or 2 argument(s), got 3"),
        ("$(dirname x)", "expects 0 argument(s)"),
        ("$(var a", "unterminated"),
        ("$(var 'a)", "unterminated ' quote"),
        ("$(var  a)", "empty substitution argument"),
        ("$( var a)", "expected a substitution name"),
        ("$(var a(b))", "unexpected '('"),
    ],
)
def test_substitution_syntax_errors(text, expected):
    with pytest.raises(L.SubstitutionSyntaxError, match=None) as info:
        L.parse_substitutions(text)
    assert expected in str(info.value)


# --------------------------------------------------------------------------------------------
# Parsing: supported subset
# --------------------------------------------------------------------------------------------

FULL = """
launch:
  - arg: {name: a, default: 'x', description: 'first \\\\ arg'}
  - arg:
      name: mode
      default: fast
      choice: [{value: fast}, {value: slow}]
  - arg: {name: required_one}
  - let: {name: b, value: '$(var a)-$(var required_one)'}
  - let: {name: c, value: 'skipped', if: 'false'}
  - node:
      pkg: pkg
      exec: exe
      name: n1
      namespace: ns
      exec_name: label1
      args: "--flag $(var b) 'plain text'"
      ros_args: --log-level debug
      output: both
      respawn: 'false'
      respawn_delay: 1.5
      respawn_max_retries: 2
      on_exit: shutdown
      sigterm_timeout: 2.0
      sigkill_timeout: 1.0
      unless: 'false'
      param:
        - from: $(dirname)/p.yaml
        - {name: i, value: 3}
        - {name: f, value: 2.5}
        - {name: t, value: true}
        - {name: s, value: hello}
        - {name: q, value: '123'}
        - {name: sub, value: $(var required_one)}
        - {name: typed, value: $(var required_one), type: str}
        - {name: lst, value: [1, 2, 3]}
        - name: group
          param:
            - {name: inner, value: $(var mode)}
      remap:
        - {from: in, to: /out}
      env:
        - {name: FOO, value: $(var a)}
"""


def test_parse_all_supported_elements(tmp_path):
    desc = load_text(tmp_path, FULL)
    kinds = [type(a).__name__ for a in desc.actions]
    assert kinds == ["ArgAction", "ArgAction", "ArgAction", "LetAction", "LetAction", "NodeAction"]
    a, mode, req = desc.arguments
    assert (a.name, a.default_source, a.description) == ("a", "x", "first \\ arg")
    assert mode.choices == ("fast", "slow")
    assert req.default is None
    node = desc.actions[-1]
    assert isinstance(node, L.NodeAction)
    assert node.respawn_delay == 1.5 and node.respawn_max_retries == 2
    assert node.on_exit == "shutdown" and node.condition.kind == "unless"
    assert len(node.params) == 10 and isinstance(node.params[0], L.ParamFile)
    assert node.where.file == str(tmp_path / "t.launch.yaml") and node.where.line == 10


def test_evaluate_full_command_line(tmp_path):
    desc = load_text(tmp_path, FULL)
    write(tmp_path / "p.yaml", "/**: {ros__parameters: {x: 1}}\n")
    prefix = fake_prefix(tmp_path / "prefix", {"pkg": {"exe": "#!/bin/sh\n"}})
    result = L.evaluate(
        desc, {"required_one": "7"}, environ={"PATH": ""}, ament=L.AmentIndex([prefix])
    )
    (node,) = result.nodes
    assert result.configurations == {"required_one": "7", "a": "x", "mode": "fast", "b": "x-7"}
    assert node.cmd == [
        str(prefix / "lib" / "pkg" / "exe"),
        "--flag", "x-7", "plain text",
        "--ros-args", "--log-level", "debug",
        "--ros-args",
        "-r", "__node:=n1",
        "-r", "__ns:=/ns",
        "--params-file", str(tmp_path / "p.yaml"),
        "-p", "i:=3",
        "-p", "f:=2.5",
        "-p", "t:=true",
        "-p", "s:=hello",
        "-p", "q:='123'",
        "-p", "sub:=7",
        "-p", "typed:='7'",
        "-p", "lst:=[1, 2, 3]",
        "-p", "group.inner:=fast",
        "-r", "in:=/out",
    ]  # fmt: skip
    assert node.env == {"FOO": "x"}
    assert node.label == "label1" and node.output == "both"
    assert (node.sigterm_timeout_s, node.sigkill_timeout_s) == (2.0, 1.0)
    assert node.resolved_from.startswith("ament index")


# --------------------------------------------------------------------------------------------
# Parsing: everything outside the subset is an error naming file, line and element
# --------------------------------------------------------------------------------------------

NODE_HEAD = """
launch:
  - node:
      pkg: pkg
      exec: exe
      name: bad_node
"""


@pytest.mark.parametrize(
    ("text", "expected", "line"),
    [
        ("launch:\n  - include: {file: x.launch.yaml}\n", "element 'include' is valid ROS 2", 2),
        ("launch:\n  - group: {children: [{node: {pkg: p, exec: e}}], forwarding: 'false'}\n",
         "attribute 'forwarding' of <group> is valid ROS 2", 2),
        ("launch:\n  - group: {if: 'true'}\n", "<group> needs 'children'", 2),
        ("launch:\n  - group: {scoped: 'false', children: [{let: {name: a, value: b}}]}\n",
         "'scoped' must be a YAML bool", 2),
        ("launch:\n  - executable: {cmd: ls}\n", "element 'executable' is valid", 2),
        ("launch:\n  - set_env: {name: A, value: b}\n", "element 'set_env' is valid", 2),
        ("launch:\n  - nod: {pkg: p, exec: e}\n", "element 'nod' is not a known element", 2),
        (NODE_HEAD + "      launch-prefix: gdb\n", "'launch-prefix' of <node> is valid ROS 2", 6),
        (NODE_HEAD + "      cwd: /tmp\n", "attribute 'cwd' of <node> is valid ROS 2", 6),
        (NODE_HEAD + "      emulate_tty: true\n", "'emulate_tty' of <node> is valid ROS 2", 6),
        (NODE_HEAD + "      nmae: x\n", "attribute 'nmae' of <node> is not a known", 6),
        (NODE_HEAD + "      respawn_delay: 1\n", "'respawn_delay' must be a float", 6),
        (NODE_HEAD + "      respawn: true\n", "'respawn' must be a string, got bool", 6),
        (NODE_HEAD + "      on_exit: restart\n", "on_exit must be 'shutdown'", 6),
        (NODE_HEAD + "      args: $(eval 1)\n", "unsupported substitution '$(eval", 6),
        (NODE_HEAD + "      if: 'true'\n      unless: 'true'\n", "'if' and 'unless' cannot", 2),
        (
            NODE_HEAD + "      param: [{from: f.yaml, allow_substs: 'true'}]\n",
            "'allow_substs' of <param> is valid ROS 2",
            6,
        ),
        (
            NODE_HEAD + "      param: [{name: p, value: 1, type: double}]\n",
            "invalid parameter type 'double'",
            6,
        ),
        (
            NODE_HEAD + "      param: [{name: p, value: '1', type: int}]\n",
            "is a string but type",
            6,
        ),
        (NODE_HEAD + "      param: [{name: p, value: {a: 1}}]\n", "parameter value must be", 6),
        (NODE_HEAD + "      param: [{name: p, value: [1, a]}]\n", "one type", 6),
        (NODE_HEAD + "      param: [{name: p}]\n", "needs 'from', 'value' or nested 'param'", 6),
        (NODE_HEAD + "      remap: [{from: a, to: b, also: c}]\n", "'also' of <remap>", 6),
        (NODE_HEAD + "      env: [{name: A}]\n", "<env> requires attribute 'value'", 6),
        (NODE_HEAD + "      remap: {from: a, to: b}\n", "must be a non-empty list of mappings", 6),
        ("launch:\n  - arg: {name: a, default: false}\n", "'default' must be a string", 2),
        ("launch:\n  - arg: {name: a, defualt: x}\n", "'defualt' of <arg> is not a known", 2),
        ("launch:\n  - arg: {name: a, choice: [{value: x, v: y}]}\n", "'v' of <choice>", 2),
        ("launch:\n  - let: {name: a}\n", "<let> requires attribute 'value'", 2),
        ("launch:\n  - node: {exec: e}\n", "<node> requires 'pkg'", 2),
        ("launch:\n  - node: {pkg: p, exec: e, pkg: q}\n", "duplicate key 'pkg'", 2),
        ("launch:\n  - node: {pkg: p, exec: e}\n    arg: {name: x}\n", "exactly one key", 2),
        ("launch:\n  children: []\n", "must be a list of elements", 1),
        ("nodes: []\n", "single key 'launch'", 1),
        ("launch: [\n", "invalid YAML", 2),
    ],
)
def test_unsupported_or_invalid_is_an_error_with_location(tmp_path, text, expected, line):
    message = parse_error(tmp_path, text)
    assert expected in message
    assert message.split(":")[1] == str(line), message


def test_error_names_the_element(tmp_path):
    message = parse_error(tmp_path, NODE_HEAD + "      param: [{name: p, value: 1, bad: 2}]\n")
    assert "node 'bad_node' > param[0]" in message


def test_only_yaml_launch_files(tmp_path):
    with pytest.raises(L.LaunchError, match="only YAML launch files"):
        L.load_launch_file(write(tmp_path / "x.launch.py", "x = 1\n"))
    with pytest.raises(L.LaunchError, match="cannot read launch file"):
        L.load_launch_file(tmp_path / "missing.launch.yaml")


# --------------------------------------------------------------------------------------------
# Evaluation: substitutions, arguments, conditions
# --------------------------------------------------------------------------------------------


def evaluate_text(tmp_path, text, args=None, environ=None, **kw):
    desc = load_text(tmp_path, text)
    prefix = fake_prefix(tmp_path / "prefix", {"pkg": {"exe": "#!/bin/sh\n"}})
    return L.evaluate(
        desc, args or {}, environ=environ or {"PATH": ""}, ament=L.AmentIndex([prefix]), **kw
    )


def lets(tmp_path, values: dict[str, str], args=None, environ=None) -> dict[str, str]:
    body = "".join(f'  - let: {{name: {k}, value: "{v}"}}\n' for k, v in values.items())
    return evaluate_text(tmp_path, "launch:\n" + body, args, environ).configurations


def test_substitution_resolution(tmp_path):
    share = tmp_path / "prefix" / "share"
    got = lets(
        tmp_path,
        {
            "e": "$(env HOME_X)",
            "d": "$(env MISSING 'def ault')",
            "p": "$(find-pkg-share pkg)",
            "pp": "$(find-pkg-prefix pkg)",
            "dn": "$(dirname)",
            "fn": "$(filename)",
            "v": "$(var e)-$(var undefined fallback)",
            "n": "$(env $(var e) nested)",
        },
        environ={"HOME_X": "hx", "PATH": ""},
    )
    assert got["e"] == "hx" and got["d"] == "def ault"
    assert got["p"] == str(share / "pkg") and got["pp"] == str(tmp_path / "prefix")
    assert got["dn"] == str(tmp_path) and got["fn"] == str(tmp_path / "t.launch.yaml")
    assert got["v"] == "hx-fallback" and got["n"] == "nested"


@pytest.mark.parametrize(
    ("value", "expected"),
    [
        ("$(var nope)", "launch configuration 'nope' does not exist"),
        ("$(env NOPE_NOT_SET)", "environment variable 'NOPE_NOT_SET' does not exist"),
        ("$(find-pkg-share nopkg)", "package 'nopkg' not found"),
    ],
)
def test_substitution_failures_name_the_element(tmp_path, value, expected):
    with pytest.raises(L.LaunchFileError) as info:
        lets(tmp_path, {"x": value})
    assert expected in str(info.value) and "let 'x'" in str(info.value)
    assert str(info.value).startswith(f"{tmp_path / 't.launch.yaml'}:2:")


def test_find_pkg_share_of_own_package_is_the_launch_files_package_dir(tmp_path):
    write(tmp_path / "src" / "package.xml", "<package><name>mine</name></package>\n")
    text = "launch:\n  - let: {name: s, value: $(find-pkg-share mine)}\n"
    desc = L.load_launch_file(write(tmp_path / "src" / "launch" / "x.launch.yaml", text))
    result = L.evaluate(desc, {}, environ={}, ament=L.AmentIndex([]))
    assert result.configurations["s"] == str(tmp_path / "src")


ARGS = """
launch:
  - arg: {name: a, default: da}
  - arg: {name: m, default: x, choice: [{value: x}, {value: y}]}
  - let: {name: l, value: $(var a)}
  - let: {name: a, value: overridden, if: $(var flip)}
  - arg: {name: flip, default: 'false'}
"""


def test_arguments_cli_defaults_let_and_choices(tmp_path):
    # $(var flip) is used before its arg: declared -> only works when passed on the CLI.
    with pytest.raises(L.LaunchFileError, match="'flip' does not exist"):
        evaluate_text(tmp_path, ARGS)
    got = evaluate_text(tmp_path, ARGS, {"flip": "false"}).configurations
    assert got == {"flip": "false", "a": "da", "m": "x", "l": "da"}
    got = evaluate_text(tmp_path, ARGS, {"a": "cli", "flip": "TRUE", "m": "y"}).configurations
    assert got == {"a": "overridden", "flip": "TRUE", "m": "y", "l": "cli"}
    with pytest.raises(L.LaunchFileError, match="'m' = 'z' is not one of the valid choices: x, y"):
        evaluate_text(tmp_path, ARGS, {"m": "z", "flip": "0"})
    with pytest.raises(L.LaunchError, match="unknown launch argument.*typo"):
        evaluate_text(tmp_path, ARGS, {"typo": "1"})


def test_required_argument(tmp_path):
    text = "launch:\n  - arg: {name: r, description: the thing}\n"
    with pytest.raises(L.LaunchFileError, match="required launch argument 'r'.*the thing"):
        evaluate_text(tmp_path, text)
    assert evaluate_text(tmp_path, text, {"r": ""}).configurations == {"r": ""}


@pytest.mark.parametrize(
    ("attr", "value", "started"),
    [
        ("if", "true", True), ("if", "True", True), ("if", "1", True), ("if", " false ", False),
        ("if", "0", False), ("unless", "true", False), ("unless", "false", True),
        ("unless", "0", True),
    ],
)  # fmt: skip
def test_if_unless(tmp_path, attr, value, started):
    text = launch_text("  - arg: {name: c}\n", node_yaml("n", "exe", extra=f"{attr}: $(var c)\n"))
    nodes = evaluate_text(tmp_path, text, {"c": value}).nodes
    assert [n.label for n in nodes] == (["n"] if started else [])


def test_invalid_condition_value(tmp_path):
    text = launch_text("  - arg: {name: c}\n", node_yaml("n", "exe", extra="if: $(var c)\n"))
    with pytest.raises(L.LaunchFileError, match="evaluates to 'yes'; expected true/false/1/0"):
        evaluate_text(tmp_path, text, {"c": "yes"})


# --------------------------------------------------------------------------------------------
# Command-line construction
# --------------------------------------------------------------------------------------------


def test_quotes_spanning_a_substitution_are_an_error(tmp_path):
    extra = "args: \"'$(var v)'\"\n"
    text = launch_text("  - arg: {name: v, default: x}\n", node_yaml("n", "exe", extra=extra))
    with pytest.raises(L.LaunchFileError, match="quotes cannot span a substitution"):
        evaluate_text(tmp_path, text)


def test_split_cmdline_like_ros2_launch():
    def split(text):
        return [
            "".join(p if isinstance(p, str) else f"<{p.kind}>" for p in a)
            for a in L.split_cmdline(L.parse_substitutions(text))
        ]

    assert split("a 'b c' d") == ["a", "b c", "d"]
    assert split("$(var x)/f.yaml --opt $(var y)") == ["<var>/f.yaml", "--opt", "<var>"]
    assert split("pre$(var x) $(var y)post") == ["pre<var>", "<var>post"]
    assert split("  a  ") == ["a"]


def test_substitution_values_are_not_split(tmp_path):
    text = launch_text(
        "  - arg: {name: v, default: 'two words'}\n",
        node_yaml("n", "exe", extra="args: --x $(var v)\n"),
    )
    (node,) = evaluate_text(tmp_path, text).nodes
    assert node.cmd[1:3] == ["--x", "two words"]


@pytest.mark.parametrize(
    ("value", "rendered"),
    [
        (True, "true"), (False, "false"), (3, "3"), (2.0, "2.0"), (1e-5, "1e-05"),
        ("abc", "abc"), ("", "''"), ("true", "'true'"), ("12", "'12'"), ("a: b", "'a: b'"),
        ("it's", "it's"), ("'q'", "'''q'''"), ([1, 2], "[1, 2]"), (["a", "b"], "['a', 'b']"),
        ([True], "[true]"), (float("inf"), ".inf"),
    ],
)  # fmt: skip
def test_render_param_value(value, rendered):
    assert L.render_param_value(value) == rendered


@pytest.mark.parametrize(
    ("value", "type_", "arg", "rendered"),
    [
        ("$(var v)", None, "false", "false"),
        ("$(var v)", None, "12", "12"),
        ("$(var v)", None, "", "''"),
        ("$(var v)", None, "[1, 2]", "[1, 2]"),
        ("$(var v)", "str", "12", "'12'"),
        ("$(var v)", "str", "", "''"),
        ("$(var v)", "int", "12", "12"),
        ("$(var v)", "float", "1", "1.0"),
        ("$(var v)", "bool", "True", "true"),
        ("$(var v)", "list_of_int", "[1, 2]", "[1, 2]"),
        ("$(var v)", "yaml", "x", "x"),
        ("plain", None, "unused", "plain"),
        ("7", None, "unused", "'7'"),
    ],
)
def test_param_value_semantics(tmp_path, value, type_, arg, rendered):
    type_line = f", type: {type_}" if type_ else ""
    extra = f'param: [{{name: p, value: "{value}"{type_line}}}]\n'
    text = launch_text("  - arg: {name: v}\n", node_yaml("n", "exe", extra=extra))
    (node,) = evaluate_text(tmp_path, text, {"v": arg}).nodes
    assert node.cmd[-1] == f"p:={rendered}"


@pytest.mark.parametrize(
    ("type_", "arg", "expected"),
    [
        ("int", "x", "is not a valid int"),
        ("bool", "maybe", "is not a valid bool"),
        ("list_of_int", "[a]", "is not a YAML list of int"),
        (None, "{a: 1}", "is not a bool, int, float, string"),
    ],
)
def test_param_value_errors(tmp_path, type_, arg, expected):
    type_line = f", type: {type_}" if type_ else ""
    extra = f'param: [{{name: p, value: "$(var v)"{type_line}}}]\n'
    text = launch_text("  - arg: {name: v}\n", node_yaml("n", "exe", extra=extra))
    with pytest.raises(L.LaunchFileError, match=expected):
        evaluate_text(tmp_path, text, {"v": arg})


def test_namespace_and_name_validation(tmp_path):
    text = launch_text(node_yaml("n", "exe", extra="namespace: a/b\n"))
    (node,) = evaluate_text(tmp_path, text).nodes
    assert node.cmd[-4:] == ["-r", "__node:=n", "-r", "__ns:=/a/b"]
    with pytest.raises(L.LaunchFileError, match="invalid node name"):
        evaluate_text(tmp_path, launch_text(node_yaml("bad-name", "exe")))
    with pytest.raises(L.LaunchFileError, match="node name /n is already used"):
        evaluate_text(tmp_path, launch_text(node_yaml("n", "exe"), node_yaml("n", "exe")))


def test_missing_and_invalid_param_files_are_named(tmp_path):
    extra = "param: [{from: $(dirname)/nope.yaml}]\n"
    with pytest.raises(L.LaunchFileError) as info:
        evaluate_text(tmp_path, launch_text(node_yaml("n", "exe", extra=extra)))
    assert f"parameter file not found: {tmp_path / 'nope.yaml'}" in str(info.value)
    write(tmp_path / "bad.yaml", "a: [\n")
    extra = "param: [{from: $(dirname)/bad.yaml}]\n"
    with pytest.raises(L.LaunchFileError, match="bad.yaml is not valid YAML"):
        evaluate_text(tmp_path, launch_text(node_yaml("n", "exe", extra=extra)))


# --------------------------------------------------------------------------------------------
# Executable resolution (ros2 run rules, then PATH)
# --------------------------------------------------------------------------------------------


def test_find_executable_like_ros2_run(tmp_path):
    first = fake_prefix(tmp_path / "first", {"pkg": {"exe": "#!/bin/sh\n"}})
    second = fake_prefix(tmp_path / "second", {"pkg": {"exe": "#!/bin/sh\n", "only2": ""}})
    (second / "lib" / "pkg" / "only2").chmod(0o644)  # not executable: ros2 run ignores it
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    for name in ("exe", "onpath"):
        (bin_dir / name).write_text("#!/bin/sh\n")
        (bin_dir / name).chmod(0o755)
    index = L.AmentIndex([first, second])
    path, how = L.find_executable("pkg", "exe", index, str(bin_dir))
    assert path == first / "lib" / "pkg" / "exe" and how.startswith("ament index")
    path, how = L.find_executable("pkg", "onpath", index, str(bin_dir))
    assert path == bin_dir / "onpath" and how == "PATH"
    path, how = L.find_executable("other", "onpath", index, str(bin_dir))
    assert path == bin_dir / "onpath"
    path, how = L.find_executable("pkg", "only2", index, str(bin_dir))
    assert path is None and "no executable" in how
    path, how = L.find_executable("nopkg", "zzz_not_anywhere", index, str(bin_dir))
    assert path is None and "package 'nopkg' is not in the ament index" in how


def test_missing_executable_is_an_error(tmp_path):
    with pytest.raises(L.LaunchFileError, match="executable 'zzz_nope' of package 'pkg' not found"):
        evaluate_text(tmp_path, launch_text(node_yaml("n", "zzz_nope")))


def test_ament_index_from_environ():
    index = L.AmentIndex.from_environ({"AMENT_PREFIX_PATH": "/a:/b"})
    assert index.prefixes == [Path("/a"), Path("/b")] and index.from_env
    index = L.AmentIndex.from_environ({})
    assert index.prefixes == [Path(sys.prefix)] and not index.from_env


def test_child_environment():
    env = L.child_environment(
        {"A": "1", "_ROS_WHEELS_BOOTSTRAP_COMPLETE": "1"}, {"B": "2"}, L.AmentIndex([Path("/p")])
    )
    assert env == {"A": "1", "B": "2", "PYTHONUNBUFFERED": "1"}
    env = L.child_environment({}, {}, L.AmentIndex([Path("/v")], from_env=False))
    assert env["AMENT_PREFIX_PATH"] == "/v"


# --------------------------------------------------------------------------------------------
# The shipped launch file
# --------------------------------------------------------------------------------------------


@pytest.fixture
def shipped_env(tmp_path):
    config = tmp_path / "config"
    for name in CONFIG_FILES:
        write(config / f"{name}.yaml", "/**:\n  ros__parameters: {}\n")
    exes = (*NODES, "excavator_driver_wait")
    prefix = fake_prefix(tmp_path / "prefix", {PKG: {n: "#!/bin/sh\n" for n in exes}})
    return config, L.AmentIndex([prefix]), prefix


def test_shipped_launch_file_arguments():
    desc = L.load_launch_file(SHIPPED)
    args = {a.name: a for a in desc.arguments}
    assert list(args) == [
        "lockstep", "driver", "one_process", "thread_priority", "lock_memory", "config_dir",
        "plant_file", "table_dir", "record", "session",
    ]
    assert args["lockstep"].default_source == "false"
    assert args["driver"].default_source == "sim" and args["driver"].choices == ("sim", "external")
    assert args["config_dir"].default_source == "$(find-pkg-share excavator_osc)/config"
    assert args["plant_file"].default_source == "plant.yaml"
    assert args["table_dir"].default_source == "tables"
    assert args["record"].default_source == "true"
    assert args["session"].default_source == ""
    assert args["one_process"].default_source == "false"
    assert args["thread_priority"].default_source == "0"
    assert args["lock_memory"].default_source == "false"


def test_shipped_launch_file_commands(shipped_env):
    config, index, prefix = shipped_env
    result = L.evaluate(
        L.load_launch_file(SHIPPED),
        {"config_dir": str(config), "session": "007"},
        environ={"PATH": ""},
        ament=index,
    )
    cmds = {n.label: n.cmd for n in result.nodes}
    assert list(cmds) == list(NODES)
    lib = prefix / "lib" / PKG

    def expected(name, files, *params):
        cmd = [str(lib / name), "--ros-args", "-r", f"__node:={name}"]
        for f in files:
            cmd += ["--params-file", str(config / f"{f}.yaml")]
        for p in params:
            cmd += ["-p", p]
        return cmd

    rt = ("thread_priority:=0", "lock_memory:=false")
    assert cmds["valve_sim"] == expected(
        "valve_sim", ["valve_sim"], "plant_file:=plant.yaml", "time_mode:=realtime", *rt
    )
    # real time: the softer inner loop's file after the HI's own
    assert cmds["hardware_interface"] == expected(
        "hardware_interface", ["hardware_interface", "hardware_interface_realtime"],
        "lockstep:=false", "use_sim_time:=false", *rt
    )
    assert cmds["osc_controller"] == expected(
        "osc_controller",
        ["osc_controller"],
        "table_dir:=tables",
        "lockstep:=false",
        "use_sim_time:=false",
        *rt,
    )
    assert cmds["recorder"] == expected(
        "recorder", ["recorder"], "session:='007'", "use_sim_time:=false"
    )
    assert all(n.output == "screen" for n in result.nodes)


def test_shipped_launch_file_options(shipped_env):
    config, index, _ = shipped_env
    desc = L.load_launch_file(SHIPPED)
    result = L.evaluate(
        desc,
        {"config_dir": str(config), "record": "false", "lockstep": "true"},
        environ={"PATH": ""},
        ament=index,
    )
    assert [n.label for n in result.nodes] == ["valve_sim", "hardware_interface", "osc_controller"]
    assert "time_mode:=lockstep" in result.nodes[0].cmd
    assert all(
        "use_sim_time:=true" in n.cmd and "lockstep:=true" in n.cmd for n in result.nodes[1:]
    )
    # lockstep with valve_sim: the stiff inner loop alone (the real-time file is not applied)
    hi = result.nodes[1].cmd
    assert str(config / "hardware_interface.yaml") in hi
    assert str(config / "hardware_interface_realtime.yaml") not in hi
    with pytest.raises(L.LaunchFileError, match=r"'lockstep' = 'on\?' is not one of the valid"):
        L.evaluate(desc, {"config_dir": str(config), "lockstep": "on?"}, ament=index)
    # the conditions compare the flags' text: a boolean spelled otherwise is refused, not
    # silently matched by neither hardware_interface entry
    with pytest.raises(L.LaunchFileError, match=r"'lockstep' = 'True' is not one of the valid"):
        L.evaluate(desc, {"config_dir": str(config), "lockstep": "True"}, ament=index)


@pytest.mark.parametrize("lockstep", ["false", "true"])
def test_shipped_launch_file_driver_external(shipped_env, lockstep):
    """driver:=external: everything but valve_sim, plus driver_wait reporting the wait."""
    config, index, prefix = shipped_env
    desc = L.load_launch_file(SHIPPED)
    args = {"config_dir": str(config), "lockstep": lockstep}
    result = L.evaluate(desc, {**args, "driver": "external"}, environ={"PATH": ""}, ament=index)
    labels = [n.label for n in result.nodes]
    assert labels == ["driver_wait", "hardware_interface", "osc_controller", "recorder"]
    wait = result.nodes[0]
    assert wait.cmd[:2] == [str(prefix / "lib" / PKG / "excavator_driver_wait"), "--follow"]
    assert all(f"use_sim_time:={lockstep}" in n.cmd for n in result.nodes[1:])
    # an external driver's valve is unknown: the valve-robust inner loop in both modes
    assert str(config / "hardware_interface_realtime.yaml") in result.nodes[1].cmd
    sim = L.evaluate(desc, {**args, "driver": "sim"}, environ={"PATH": ""}, ament=index)
    assert [n.label for n in sim.nodes][0] == "valve_sim"
    assert f"time_mode:={'lockstep' if lockstep == 'true' else 'realtime'}" in sim.nodes[0].cmd
    with pytest.raises(L.LaunchFileError, match="'driver' = 'hardware' is not one of the valid"):
        L.evaluate(desc, {**args, "driver": "hardware"}, environ={"PATH": ""}, ament=index)


def test_shipped_launch_file_names_missing_config(shipped_env):
    config, index, _ = shipped_env
    (config / "valve_sim.yaml").unlink()
    with pytest.raises(L.LaunchFileError) as info:
        L.evaluate(L.load_launch_file(SHIPPED), {"config_dir": str(config)}, ament=index)
    assert f"parameter file not found: {config / 'valve_sim.yaml'}" in str(info.value)
    assert "node 'valve_sim'" in str(info.value)


def test_shipped_launch_file_default_config_dir_is_the_checkout_from_a_checkout(shipped_env):
    _, index, _ = shipped_env
    result = L.evaluate(L.load_launch_file(SHIPPED), {}, ament=index, check_files=False)
    assert result.configurations["config_dir"] == str(REPO / "config")


def test_main_list_args_and_dry_run(shipped_env, capsys, monkeypatch):
    config, _, prefix = shipped_env
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(prefix))
    assert L.main(["--list-args"]) == 0
    out = capsys.readouterr().out
    assert "'lockstep':" in out and "'plant_file':" in out
    assert L.main(["--dry-run", str(SHIPPED), f"config_dir:={config}", "record:=false"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in out] == ["[valve_sim]", "[hardware_interface]",
                                                 "[osc_controller]"]  # fmt: skip
    assert L.main(["--dry-run", f"config_dir:={config}", "bogus:=1"]) == 2
    assert "unknown launch argument(s) bogus" in capsys.readouterr().err
    assert L.main(["--dry-run", "x:1=", "y"]) == 2


def test_main_package_and_file_form(shipped_env, capsys, monkeypatch):
    config, _, prefix = shipped_env
    share = prefix / "share" / PKG / "launch"
    share.mkdir(parents=True)
    (share / "excavator.launch.yaml").write_text(SHIPPED.read_text())
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(prefix))
    assert L.main(["--dry-run", PKG, "excavator.launch.yaml", f"config_dir:={config}"]) == 0
    assert len(capsys.readouterr().out.splitlines()) == 4


# --------------------------------------------------------------------------------------------
# Process supervision (real launcher subprocess, dummy nodes)
# --------------------------------------------------------------------------------------------


def three_nodes(h: Harness, modes=("normal", "normal", "normal"), extra="") -> Path:
    h.prefix_exes("a", "b", "c")
    nodes = [node_yaml(n, mode=m, extra=extra) for n, m in zip("abc", modes, strict=True)]
    return write(h.tmp / "t.launch.yaml", launch_text(*nodes))


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_is_forwarded_and_all_children_stop(harness, sig):
    proc = harness.start(three_nodes(harness))
    infos = {n: harness.started(n) for n in "abc"}
    wait_for(lambda: all(f"[{n}] hello from {n}" in harness.text() for n in "abc"), what="output")
    proc.send_signal(sig)
    assert harness.wait_exit(proc) == 0, harness.text()
    for name, info in infos.items():
        assert harness.stopped(name) == sig.name
        assert info["pgid"] == info["pid"]  # own process group
        wait_for(lambda pid=info["pid"]: not pid_alive(pid), what=f"{name} to be gone")
    text = harness.text()
    assert f"[launch] shutting down: received {sig.name}" in text
    assert "[a] to stderr from a" in text
    assert "all processes stopped cleanly" in text


def test_child_exit_stops_the_others_and_fails(harness):
    proc = harness.start(three_nodes(harness, ("normal", "normal", "exit3")), DUMMY_WAIT_FOR="a,b")
    assert harness.wait_exit(proc) == 1, harness.text()
    text = harness.text()
    assert "[launch] c exited with code 3" in text
    assert "exiting with failure: c exited with code 3" in text
    for name in "ab":
        assert harness.stopped(name) == "SIGINT"  # stopped cleanly, SIGINT first
        pid = json.loads((harness.out_dir / f"{name}.started").read_text())["pid"]
        assert not pid_alive(pid)


def test_children_ignoring_sigint_are_escalated(harness):
    path = three_nodes(harness, ("normal", "ignore", "ignore_int"))
    proc = harness.start(path, "--sigterm-timeout", "0.3", "--sigkill-timeout", "0.3")
    infos = {n: harness.started(n) for n in "abc"}
    proc.send_signal(signal.SIGINT)
    assert harness.wait_exit(proc) == 1, harness.text()  # escalation = unclean shutdown
    text = harness.text()
    assert harness.stopped("a") == "SIGINT"
    assert harness.stopped("c") == "SIGTERM"
    assert harness.stopped("b") is None
    assert "b did not stop within its sigkill_timeout after SIGTERM: sending SIGKILL" in text
    assert "c did not stop within its sigterm_timeout after SIGINT: sending SIGTERM" in text
    assert "b exited with code -9 (killed by SIGKILL)" in text
    assert not any(pid_alive(i["pid"]) for i in infos.values())


def test_second_signal_escalates_immediately(harness):
    h = harness
    h.prefix_exes("a")
    path = write(h.tmp / "t.launch.yaml", launch_text(node_yaml("a", mode="ignore")))
    proc = h.start(path, "--sigterm-timeout", "60", "--sigkill-timeout", "60")
    info = h.started("a")
    proc.send_signal(signal.SIGINT)
    wait_for(lambda: "shutting down" in h.text(), what="shutdown to begin")
    proc.send_signal(signal.SIGINT)
    wait_for(lambda: "sending SIGTERM" in h.text(), what="escalation to SIGTERM")
    proc.send_signal(signal.SIGINT)
    assert h.wait_exit(proc) == 1
    assert "sending SIGKILL" in h.text() and not pid_alive(info["pid"])


def test_executables_resolved_through_ament_prefix_then_path(harness):
    h = harness
    h.prefix_exes("a")
    h.path_exe("a", '#!/bin/sh\ntouch "$DUMMY_DIR/decoy_ran"\nexit 7\n')  # must not be used
    h.path_exe("only_on_path")
    text = launch_text(
        node_yaml("a", extra="param: [{name: x, value: 1}]\nremap: [{from: f, to: t}]\n"),
        node_yaml("p", exe="only_on_path", extra="args: --flag 'two words'\n"),
    )
    path = write(h.tmp / "t.launch.yaml", text)
    proc = h.start(path)
    a, p = h.started("a"), h.started("p")
    assert a["argv"] == [
        str(h.prefix / "lib" / "pkg" / "a"),
        "--ros-args", "-r", "__node:=a", "-p", "x:=1", "-r", "f:=t",
    ]  # fmt: skip
    assert p["argv"] == [str(h.bin / "only_on_path"), "--flag", "two words",
                         "--ros-args", "-r", "__node:=p"]  # fmt: skip
    proc.send_signal(signal.SIGINT)
    assert h.wait_exit(proc) == 0, h.text()
    assert not (h.out_dir / "decoy_ran").exists()


def test_child_environment_and_lots_of_output(harness):
    h = harness
    h.prefix_exes("chatty", "quiet")
    text = launch_text(
        node_yaml("chatty", mode="chatty"),
        node_yaml("quiet", env={"DUMMY_FOO": "bar"}),
    )
    # (_ROS_WHEELS_BOOTSTRAP_COMPLETE removal: see test_child_environment; a venv child's own
    # bootstrapper sets it again when it re-execs, so it cannot be observed from the child.)
    proc = h.start(write(h.tmp / "t.launch.yaml", text))
    info = h.started("quiet")
    assert info["env"]["DUMMY_FOO"] == "bar"
    assert info["env"]["PYTHONUNBUFFERED"] == "1"
    wait_for((h.out_dir / "chatty.chatted").exists, what="2 MB of output to be written")
    wait_for(lambda: "[chatty] line 19999 x" in h.text(), what="all output to be forwarded")
    proc.send_signal(signal.SIGINT)
    assert h.wait_exit(proc) == 0, h.text()[-2000:]
    lines = [ln for ln in h.text().splitlines() if ln.startswith("[chatty] line ")]
    assert len(lines) == 20000


def test_missing_param_file_fails_before_starting_anything(harness):
    h = harness
    h.prefix_exes("a", "b")
    text = launch_text(
        node_yaml("a"), node_yaml("b", extra="param: [{from: $(dirname)/missing.yaml}]\n")
    )
    proc = h.start(write(h.tmp / "t.launch.yaml", text))
    assert h.wait_exit(proc) == 2
    assert f"parameter file not found: {h.tmp / 'missing.yaml'}" in h.text()
    assert list(h.out_dir.iterdir()) == []  # nothing was started


def test_respawn(harness):
    h = harness
    h.prefix_exes("r")
    extra = "respawn: 'true'\nrespawn_delay: 0.0\n"
    text = launch_text(node_yaml("r", mode="exit_first", extra=extra))
    path = write(h.tmp / "t.launch.yaml", text)
    proc = h.start(path)
    wait_for(lambda: h.started("r")["run"] == 2, what="the respawned run to start")
    info = h.started("r")
    proc.send_signal(signal.SIGINT)
    assert h.wait_exit(proc) == 0, h.text()
    assert "respawning r in 0 s (respawn 1)" in h.text()
    assert not pid_alive(info["pid"])


def test_output_log_goes_to_launch_log(harness):
    h = harness
    h.prefix_exes("a")
    text = launch_text(node_yaml("a").replace("output: screen", "output: log"))
    proc = h.start(write(h.tmp / "t.launch.yaml", text))
    h.started("a")
    wait_for(lambda: "[a] to stderr from a" in h.text(), what="stderr on screen")
    proc.send_signal(signal.SIGINT)
    assert h.wait_exit(proc) == 0
    assert "[a] hello from a" not in h.text()  # stdout only in the log file
    (log,) = (h.tmp / "log").glob("*/launch.log")
    assert "[a] hello from a" in log.read_text()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux-only")
def test_children_get_sigint_if_the_launcher_is_killed(harness):
    proc = harness.start(three_nodes(harness))
    infos = {n: harness.started(n) for n in "abc"}
    proc.kill()
    proc.wait(timeout=TIMEOUT_S)
    for name, info in infos.items():
        wait_for(lambda n=name: harness.stopped(n) == "SIGINT", what=f"{name} to get SIGINT")
        wait_for(lambda pid=info["pid"]: not pid_alive(pid), what=f"{name} to exit")


@pytest.mark.parametrize("lockstep", ["false", "true"])
def test_shipped_launch_file_one_process(shipped_env, lockstep):
    """one_process:=true: driver_side (valve_sim + hardware_interface) instead of the two,
    with both nodes' parameter files; nothing changes for the controller and the recorder."""
    config, index, prefix = shipped_env
    (config / "hardware_interface_realtime.yaml").write_text("/**:\n  ros__parameters: {}\n")
    desc = L.load_launch_file(SHIPPED)
    args = {"config_dir": str(config), "lockstep": lockstep, "one_process": "true",
            "thread_priority": "50"}
    exe = prefix / "lib" / PKG / "driver_side"
    exe.write_text("#!/bin/sh\n")
    exe.chmod(0o755)
    result = L.evaluate(desc, args, environ={"PATH": ""}, ament=index)
    labels = [n.label for n in result.nodes]
    assert labels == ["driver_side", "osc_controller", "recorder"], labels
    cmd = result.nodes[0].cmd
    files = [cmd[i + 1] for i, a in enumerate(cmd) if a == "--params-file"]
    want = ["valve_sim", "hardware_interface"] + (
        [] if lockstep == "true" else ["hardware_interface_realtime"])
    assert files == [str(config / f"{f}.yaml") for f in want]
    assert "__node:=driver_side" not in " ".join(cmd)  # a name would rename both nodes
    assert f"lockstep:={lockstep}" in cmd and "thread_priority:=50" in cmd
    assert "thread_priority:=50" in result.nodes[1].cmd
