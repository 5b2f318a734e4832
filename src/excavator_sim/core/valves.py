"""Valve variants for robustness studies: other spool dynamics and a transport delay between
the hardware interface's output and the valve, without touching the plant's integrator.

The plant of ``config/plant.yaml`` has a first-order spool (``ValveParams.bandwidth_hz``).
A real machine's valves may be slower, second order (a two-stage servo valve: natural
frequency 40-100 Hz, damping 0.5-0.9) and fed through a few milliseconds of latency (bus,
driver, scheduling). :class:`ValveVariant` describes such a valve; :func:`transparent_valve`
gives the plant params whose own spool is made practically instantaneous, and
:class:`ValveStage` runs the variant's dynamics and delay in front of it, sub-step by
sub-step (:func:`excavator_sim.core.closed_loop.run_closed_loop`, argument ``valve``).

Per joint: ``first_order``: ``T dx/dt = u(t - L) - x``, ``T = 1/(2 pi f)``;
``second_order``: ``x'' = w^2 (u(t - L) - x) - 2 zeta w x'``, ``w = 2 pi f``. The spool
position is saturated to [-1, 1] by the plant (its stop).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from .plant import Plant, PlantParams, PlantState

__all__ = ["ValveVariant", "ValveStage", "transparent_valve", "VALVE_MODELS"]

VALVE_MODELS = ("first_order", "second_order")

#: bandwidth the plant's own first-order spool gets when a :class:`ValveStage` drives it, Hz
#: (time constant 16 us, below the 200 us sub-step: the plant's spool follows within a step)
TRANSPARENT_HZ = 1.0e4


@dataclass(frozen=True)
class ValveVariant:
    """Spool dynamics and latency of a valve variant (same for all three joints).

    Attributes:
        model: ``"first_order"`` or ``"second_order"``.
        bandwidth_hz: first-order bandwidth or second-order natural frequency, Hz.
        damping_ratio: second order only.
        latency_s: transport delay from the command to the valve, s (resolved to the plant's
            sub-step).
    """

    model: str = "first_order"
    bandwidth_hz: float = 45.0
    damping_ratio: float = 0.7
    latency_s: float = 0.0

    def __post_init__(self) -> None:
        if self.model not in VALVE_MODELS:
            raise ValueError(f"valve model: one of {list(VALVE_MODELS)}, got {self.model!r}")
        if not self.bandwidth_hz > 0:
            raise ValueError(f"valve bandwidth_hz must be > 0, got {self.bandwidth_hz}")
        if not self.damping_ratio > 0:
            raise ValueError(f"valve damping_ratio must be > 0, got {self.damping_ratio}")
        if not 0 <= self.latency_s <= 0.05:
            raise ValueError(f"valve latency_s must be in [0, 0.05] s, got {self.latency_s}")

    def label(self) -> str:
        m = "1st" if self.model == "first_order" else f"2nd z{self.damping_ratio:.1f}"
        return f"{m} {self.bandwidth_hz:.0f} Hz +{1e3 * self.latency_s:.0f} ms"


def transparent_valve(p: PlantParams) -> PlantParams:
    """``p`` with its own spool made practically instantaneous (a stage drives it)."""
    return replace(p, valve=replace(p.valve, bandwidth_hz=(TRANSPARENT_HZ,) * 3))


class ValveStage:
    """Runs a :class:`ValveVariant` in front of a plant whose own spool is transparent."""

    def __init__(self, v: ValveVariant, h: float) -> None:
        self.v = v
        self.h = h
        w = 2.0 * math.pi * v.bandwidth_hz
        if v.model == "first_order":
            a = math.exp(-h * w)
            self._Ad = np.array([[a, 0.0], [0.0, 0.0]])
            self._Bd = np.array([1.0 - a, 0.0])
        else:
            A = np.array([[0.0, 1.0], [-w * w, -2.0 * v.damping_ratio * w]])
            B = np.array([0.0, w * w])
            # exact zero-order-hold discretisation by the augmented matrix exponential
            M = np.zeros((3, 3))
            M[:2, :2], M[:2, 2] = A * h, B * h
            E = _expm(M)
            self._Ad, self._Bd = E[:2, :2], E[:2, 2]
        self.x = np.zeros((2, 3))  # spool position, rate per joint
        self._cmds: list[tuple[float, NDArray[np.float64]]] = []

    def reset(self, spool: np.ndarray | None = None) -> None:
        self.x = np.zeros((2, 3))
        if spool is not None:
            self.x[0] = spool
        self._cmds = []

    def _command_at(self, t: float) -> np.ndarray:
        for tc, u in reversed(self._cmds):
            if tc <= t - self.v.latency_s + 1e-9:
                return u
        return np.zeros(3)

    def advance(
        self, plant: Plant, s: PlantState, t: float, u: np.ndarray, dt: float
    ) -> PlantState:
        """Take command ``u`` at ``t`` (s) and advance the plant ``dt`` s through the stage."""
        self._cmds.append((t, np.clip(np.asarray(u, dtype=float), -1.0, 1.0)))
        if len(self._cmds) > 256:
            del self._cmds[:-256]
        n = max(1, int(math.ceil(dt / self.h - 1e-9)))
        h = dt / n
        for j in range(n):
            uj = self._command_at(t + j * h)
            self.x = self._Ad @ self.x + np.outer(self._Bd, uj)
            s = plant.step(s, self.x[0], h)
        return s


def _expm(M: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring with a Taylor series (small matrices)."""
    norm = np.abs(M).sum(axis=1).max()
    k = max(0, int(math.ceil(math.log2(norm))) + 1) if norm > 0.5 else 0
    A = M / (2**k)
    E = np.eye(M.shape[0])
    term = np.eye(M.shape[0])
    for i in range(1, 20):
        term = term @ A / i
        E = E + term
    for _ in range(k):
        E = E @ E
    return E
