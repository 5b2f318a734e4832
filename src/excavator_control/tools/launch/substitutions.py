"""The ``$(name arg ...)`` substitution grammar of ROS 2's launch frontend (a subset).

:func:`parse_substitutions` turns a launch-file string into literal text and
:class:`Substitution` parts; evaluation is in :mod:`.evaluation`. Syntax only: nothing here
reads the environment or the file system.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from .errors import SubstitutionSyntaxError


@dataclass(frozen=True)
class Substitution:
    """One parsed ``$(kind arg ...)``; each argument is itself a sequence of parts."""

    kind: str
    args: tuple[tuple[Part, ...], ...]


Part = str | Substitution
Parts = tuple[Part, ...]

#: Supported substitutions and their (min, max) argument counts. Same meaning as in ROS 2.
SUPPORTED_SUBSTITUTIONS: dict[str, tuple[int, int]] = {
    "var": (1, 2),
    "env": (1, 2),
    "find-pkg-share": (1, 1),
    "find-pkg-prefix": (1, 1),
    "dirname": (0, 0),
    "filename": (0, 0),
    "equals": (2, 2),  # launch >= Iron (not Humble)
    "not-equals": (2, 2),
}

_IDENTIFIER = re.compile(r"[A-Za-z][A-Za-z0-9_-]*")


class _SubstitutionParser:
    """Recursive-descent parser for the ``launch`` frontend substitution grammar (subset).

    Top level: text with ``\\x`` escapes and ``$(...)``. Inside ``$(kind a b)``: arguments
    separated by single spaces; each is unquoted (no spaces, quotes or parentheses unless
    escaped) or a '...'/"..." quoted string; both may contain nested substitutions.
    """

    def __init__(self, text: str) -> None:
        self.s = text
        self.i = 0

    def error(self, message: str) -> SubstitutionSyntaxError:
        return SubstitutionSyntaxError(f"{message} at column {self.i + 1} in {self.s!r}")

    def template(self) -> Parts:
        parts: list[Part] = []
        buf: list[str] = []
        s = self.s
        while self.i < len(s):
            c = s[self.i]
            if c == "\\" and self.i + 1 < len(s):
                buf.append(s[self.i + 1])
                self.i += 2
            elif s.startswith("$(", self.i):
                if buf:
                    parts.append("".join(buf))
                    buf = []
                parts.append(self.substitution())
            else:
                buf.append(c)
                self.i += 1
        if buf:
            parts.append("".join(buf))
        return tuple(parts)

    def substitution(self) -> Substitution:
        s = self.s
        self.i += 2  # "$("
        match = _IDENTIFIER.match(s, self.i)
        if match is None:
            raise self.error("expected a substitution name after '$('")
        kind = match.group()
        self.i = match.end()
        args: list[Parts] = []
        if self.i >= len(s):
            raise self.error(f"unterminated substitution '$({kind}'")
        if s[self.i] == " ":
            while True:
                self.i += 1
                args.append(self.argument())
                if self.i >= len(s):
                    raise self.error(f"unterminated substitution '$({kind} ...'")
                if s[self.i] == ")":
                    break
                if s[self.i] != " ":
                    raise self.error(f"unexpected {s[self.i]!r} in substitution '$({kind} ...'")
        elif s[self.i] != ")":
            raise self.error(f"unexpected {s[self.i]!r} after '$({kind}'")
        self.i += 1  # ")"
        if kind not in SUPPORTED_SUBSTITUTIONS:
            raise SubstitutionSyntaxError(
                f"unsupported substitution '$({kind} ...)' in {s!r} "
                f"(supported: {', '.join(SUPPORTED_SUBSTITUTIONS)})"
            )
        low, high = SUPPORTED_SUBSTITUTIONS[kind]
        if not low <= len(args) <= high:
            expected = str(low) if low == high else f"{low} or {high}"
            raise SubstitutionSyntaxError(
                f"substitution '$({kind} ...)' expects {expected} argument(s), "
                f"got {len(args)} in {s!r}"
            )
        return Substitution(kind, tuple(args))

    def argument(self) -> Parts:
        s = self.s
        if self.i >= len(s):
            raise self.error("missing substitution argument")
        parts: list[Part] = []
        buf: list[str] = []
        quote = s[self.i] if s[self.i] in "'\"" else None
        if quote:
            self.i += 1
        while True:
            if self.i >= len(s):
                if quote:
                    raise self.error(f"unterminated {quote} quote")
                break
            c = s[self.i]
            if quote and c == quote:
                self.i += 1
                if self.i < len(s) and s[self.i] not in " )":
                    raise self.error("a quoted argument must be followed by ' ' or ')'")
                break
            if not quote and c in " )":
                break
            if c == "\\" and self.i + 1 < len(s):
                buf.append(s[self.i + 1])
                self.i += 2
            elif s.startswith("$(", self.i):
                if buf:
                    parts.append("".join(buf))
                    buf = []
                parts.append(self.substitution())
            elif not quote and c in "'\"(":
                raise self.error(f"unexpected {c!r} in unquoted substitution argument")
            else:
                buf.append(c)
                self.i += 1
        if buf:
            parts.append("".join(buf))
        if not parts and not quote:
            raise self.error("empty substitution argument (use a single space between arguments)")
        return tuple(parts)


def parse_substitutions(text: str) -> Parts:
    """Parse a launch-file string into literal text and :class:`Substitution` parts."""
    return _SubstitutionParser(text).template()


def has_substitution(parts: Parts) -> bool:
    return any(isinstance(p, Substitution) for p in parts)


def unescape(text: str) -> str:
    """Launch's ``escape_characters`` (used for names/descriptions): ``\\x`` -> ``x``."""
    return re.sub(r"\\(.)", r"\1", text)

