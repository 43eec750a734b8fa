"""Seeded camera image post-processing: rain streaks and Gaussian sensor noise (``Weather.rain``, ``sensor_noise``)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from lfp_lightning.simtown.weather import Weather

__all__ = ["ImageNoise"]


class ImageNoise:
    """Seeded image post-processing: rain streaks and Gaussian sensor noise.

    Drawing fresh normals for every pixel costs more than rasterising, so the
    noise comes from a fixed bank of standard normals ``[2H, 2W, 3]``
    (generated once from seed 0) at an ``rng``-drawn offset and sign; the
    result is deterministic for a given ``rng`` state.
    """

    def __init__(self, height: int, width: int) -> None:
        self._bank = np.random.default_rng(0).standard_normal((2 * height, 2 * width, 3), dtype=np.float32)

    def apply(self, image: NDArray[np.uint8], weather: Weather, rng: np.random.Generator) -> NDArray[np.uint8]:
        if weather.rain <= 0 and weather.sensor_noise <= 0:
            return image
        out = image.astype(np.float32)
        height, width = image.shape[:2]
        if weather.rain > 0:
            out = out * (1.0 - 0.12 * weather.rain) + out.mean(axis=(0, 1), keepdims=True) * 0.12 * weather.rain
            count = int(weather.rain * 0.004 * height * width)
            length = max(3, height // 20)
            u0 = rng.uniform(0, width, count)
            v0 = rng.uniform(-length, height, count)
            slope = rng.normal(0.25, 0.05, count)
            steps = np.arange(length)
            u = (u0[:, None] + slope[:, None] * steps[None]).astype(np.int64).ravel()
            v = (v0[:, None] + steps[None]).astype(np.int64).ravel()
            keep = (u >= 0) & (u < width) & (v >= 0) & (v < height)
            alpha = np.zeros((height, width, 1), np.float32)
            alpha[v[keep], u[keep]] = 0.35
            out = out * (1.0 - alpha) + 215.0 * alpha
        if weather.sensor_noise > 0:
            dy, dx = (int(k) for k in rng.integers(0, (self._bank.shape[0] - height, self._bank.shape[1] - width)))
            sign = 1.0 if rng.random() < 0.5 else -1.0
            out += self._bank[dy : dy + height, dx : dx + width] * (sign * weather.sensor_noise)
        np.rint(out, out=out)
        return np.clip(out, 0, 255, out=out).astype(np.uint8)
