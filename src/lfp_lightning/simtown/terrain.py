"""Smooth rolling terrain ``z(x, y)`` that lifts a flat SUMO network into 3-D.

SUMO simulates in the plane; SimTown places every road, marking, building,
vehicle and pedestrian at ``z = terrain.height(x, y) (+ the network's own z)``.
The field is a sum of a few plane waves with random directions, wavelengths
of ``wavelength_m`` and amplitudes summing to ``relief_m``: hills of several
metres over a hundred metres or so, with road grades of a few per cent, so
lanes are genuinely 3-D (a flat-ground guess from a camera is wrong in z and
in far range).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["Terrain"]


@dataclass(frozen=True)
class Terrain:
    """``z(x, y) = base + Σ_k a_k cos(w_k · (x, y) + φ_k)`` (metres)."""

    amplitudes: NDArray[np.float64]  # [K] metres
    wavevectors: NDArray[np.float64]  # [K, 2] radians per metre
    phases: NDArray[np.float64]  # [K] radians
    base: float = 0.0

    @classmethod
    def flat(cls, base: float = 0.0) -> Terrain:
        """A level plane at ``base`` metres (for networks that carry their own z)."""
        return cls(np.zeros(0), np.zeros((0, 2)), np.zeros(0), base)

    @classmethod
    def rolling(
        cls,
        seed: int,
        relief_m: float = 6.0,
        wavelength_m: tuple[float, float] = (140.0, 320.0),
        num_waves: int = 4,
    ) -> Terrain:
        """Random hills: ``num_waves`` waves, amplitudes summing to ``relief_m`` (peak height above the mean)."""
        if relief_m < 0 or num_waves < 1 or not 0 < wavelength_m[0] <= wavelength_m[1]:
            raise ValueError(
                f"Terrain.rolling: need relief_m >= 0, num_waves >= 1, 0 < wavelength_m[0] <= [1];"
                f" got {relief_m}, {num_waves}, {wavelength_m}"
            )
        rng = np.random.default_rng(seed)
        weights = rng.uniform(0.5, 1.0, num_waves)
        amplitudes = relief_m * weights / weights.sum()
        lengths = rng.uniform(wavelength_m[0], wavelength_m[1], num_waves)
        angles = rng.uniform(0.0, 2.0 * np.pi, num_waves)
        k = 2.0 * np.pi / lengths
        wavevectors = np.stack([k * np.cos(angles), k * np.sin(angles)], axis=1)
        phases = rng.uniform(0.0, 2.0 * np.pi, num_waves)
        return cls(amplitudes, wavevectors, phases)

    def height(self, x: ArrayLike, y: ArrayLike) -> NDArray[np.float64]:
        """Terrain height (metres) at world ``x, y`` (any broadcastable shapes)."""
        xa, ya = np.broadcast_arrays(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))
        z = np.full(xa.shape, self.base)
        for a, (kx, ky), phi in zip(self.amplitudes, self.wavevectors, self.phases, strict=True):
            z += a * np.cos(kx * xa + ky * ya + phi)
        return z

    def max_slope(self) -> float:
        """Upper bound on the terrain grade (rise over run)."""
        return float(np.sum(self.amplitudes * np.linalg.norm(self.wavevectors, axis=1)))
