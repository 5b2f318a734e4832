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
        # the same constants as Python floats for read() (three joints: numpy's per-call
        # overhead is most of the cost on arrays this small)
        h = plant.params.hydraulics
        self._enc = [(float(sg), float(c), int(o)) for sg, c, o in
                     zip(self.sign, self.counts_per_rad, self.offset, strict=True)]
        pr = float(h.return_pressure_pa)
        self._hyd = [(float(r), float(a), float(b), pr, pr * float(b), pr * float(a),
                      pr * (float(a) - float(b)))
                     for r, a, b in zip(h.moment_arm_m, h.cap_area_m2, h.rod_area_m2, strict=True)]

    def read(self, s: PlantState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return ``(encoder_counts int32 (3,), p_a Pa (3,), p_b Pa (3,))``.

        The arithmetic of :meth:`read_reference` joint by joint on Python floats (the same
        IEEE operations in the same order, and the same noise draws: the results are
        identical; tests/test_plant.py checks it)."""
        counts = [int(round(sg * q * c)) + o
                  for (sg, c, o), q in zip(self._enc, s.q.tolist(), strict=True)]
        if max(abs(c) for c in counts) > 2**31 - 1:  # a diverged plant: int32 wraps as before
            return self.read_reference(s)
        p_a, p_b = [], []
        for (r, a, b, pr, prb, pra, thr), tau in zip(self._hyd, s.tau_h.tolist(), strict=True):
            f = tau / r
            if f >= thr:
                p_a.append((f + prb) / a)
                p_b.append(pr)
            else:
                p_a.append(pr)
                p_b.append((pra - f) / b)
        if self.noise > 0:
            n = self.rng.normal(0.0, self.noise, 6).tolist()  # = two draws of 3, in order
            p_a = [x + e for x, e in zip(p_a, n[:3], strict=True)]
            p_b = [x + e for x, e in zip(p_b, n[3:], strict=True)]
        return (np.array(counts, dtype=np.int32), np.array([max(x, 0.0) for x in p_a]),
                np.array([max(x, 0.0) for x in p_b]))

    def read_reference(self, s: PlantState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`read` on numpy arrays (the reference form)."""
        counts = (
            np.round(self.sign * s.q * self.counts_per_rad).astype(np.int64) + self.offset
        ).astype(np.int32)
        p_a, p_b = self.plant.chamber_pressures(s.tau_h)
        if self.noise > 0:
            p_a = p_a + self.rng.normal(0.0, self.noise, 3)
            p_b = p_b + self.rng.normal(0.0, self.noise, 3)
        return counts, np.maximum(p_a, 0.0), np.maximum(p_b, 0.0)
