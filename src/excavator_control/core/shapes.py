"""Fixed-size tuple types of the three-joint arm, and their checked constructor.

Dataclass fields hold per-joint values as ``Vec3``; :func:`triple` turns any three-item iterable
(a list, a generator, a numpy array) into one, and refuses any other length with ``ValueError``.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING, TypeVar

if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import NDArray

    #: a per-joint vector as the per-message paths receive it: an array, a list of floats or
    #: a message's ``array.array``
    Floats = Sequence[float] | NDArray[np.float64]

__all__ = ["Vec3", "floats", "triple", "within"]

T = TypeVar("T")

#: One value per joint (boom, arm, bucket).
Vec3 = tuple[float, float, float]


def triple(values: Iterable[T]) -> tuple[T, T, T]:
    """``values`` as a 3-tuple; ``ValueError`` if it does not hold exactly three items."""
    items = tuple(values)
    if len(items) != 3:
        raise ValueError(f"expected 3 values, got {len(items)}")
    return items[0], items[1], items[2]


def floats(x: Floats) -> list[float]:
    """A per-joint vector as a new list of Python floats (``tolist()`` of an array or an
    ``array.array``, else the items): the per-message paths work on these."""
    tolist = getattr(x, "tolist", None)
    return [float(v) for v in (tolist() if tolist is not None else x)]


def within(values: Sequence[float], bounds: Sequence[tuple[float, float]]) -> bool:
    """Whether every value lies in its ``(lo, hi)`` (as many values as bounds; NaN never does).

    On Python floats (``array.tolist()``): for three joints a few us against tens of us for
    numpy's reductions, so the per-message plausibility checks use it and numpy only to say
    what failed."""
    if len(values) != len(bounds):
        return False
    for v, (lo, hi) in zip(values, bounds, strict=True):  # (a loop: no generator per call)
        if not lo <= v <= hi:
            return False
    return True


def all_in(values: Iterable[float], lo: float, hi: float) -> bool:
    """Whether every value lies in ``[lo, hi]`` (NaN never does); :func:`within` with one
    range for all."""
    for v in values:
        if not lo <= v <= hi:
            return False
    return True


def seq(x: Floats) -> Sequence[float]:
    """A per-joint vector for reading: a list or tuple as it is (no copy), else
    :func:`floats` (an array, an ``array.array``)."""
    t = type(x)
    return x if t is list or t is tuple else floats(x)  # type: ignore[return-value]
