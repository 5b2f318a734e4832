"""Sensor models of the simulator: quantised link encoders and noisy chamber pressures."""

from __future__ import annotations

import numpy as np

from .plant import Plant, PlantState

__all__ = ["SensorModel"]


class SensorModel:
    """Turns a plant state into what a real valve driver reads.

    Encoders: ``round(sign * q * counts_per_rad) + offset`` (int32). Pressures: the chamber
    pressures that make ``tau_h`` plus Gaussian noise from a seeded generator, floored at 0 Pa.
    Deterministic for a given seed and call sequence.
    """

    def __init__(self, plant: Plant) -> None:
        p = plant.params.sensors
        self.plant = plant
        self.counts_per_rad = np.asarray(p.encoder_counts_per_rad, dtype=float)
        self.offset = np.asarray(p.encoder_offset_counts, dtype=np.int64)
        self.sign = np.asarray(p.encoder_sign, dtype=float)
        self.noise = float(p.pressure_noise_std_pa)
        self.rng = np.random.default_rng(p.seed)

    def read(self, s: PlantState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return ``(encoder_counts int32 (3,), p_a Pa (3,), p_b Pa (3,))``."""
        counts = (
            np.round(self.sign * s.q * self.counts_per_rad).astype(np.int64) + self.offset
        ).astype(np.int32)
        p_a, p_b = self.plant.chamber_pressures(s.tau_h)
        if self.noise > 0:
            p_a = p_a + self.rng.normal(0.0, self.noise, 3)
            p_b = p_b + self.rng.normal(0.0, self.noise, 3)
        return counts, np.maximum(p_a, 0.0), np.maximum(p_b, 0.0)
