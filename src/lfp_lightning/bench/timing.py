"""Wall-clock timing shared by the benchmarks: synchronised samples, interleaving, robust summaries."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import torch

__all__ = ["interleaved_samples", "summarize", "synchronize", "time_call"]


def synchronize(device: torch.device) -> None:
    """Wait for queued work on ``device`` (a no-op on the CPU)."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def time_call(fn: Callable[[], Any], device: torch.device) -> float:
    """Seconds one call of ``fn`` takes, synchronised before and after."""
    synchronize(device)
    start = time.perf_counter()
    fn()
    synchronize(device)
    return time.perf_counter() - start


def interleaved_samples(
    fns: Mapping[str, Callable[[], Any]], device: torch.device, warmup: int, repeats: int
) -> dict[str, list[float]]:
    """Seconds per call of every ``fn``, measured round-robin so machine noise hits all of them alike.

    Each round calls every function once; the order is reversed every other
    round so no function always runs first (after the others warmed a cache).
    ``warmup`` rounds are run and discarded first. Returns ``repeats`` samples
    per name, round ``i`` of every name taken in the same round.
    """
    if repeats < 1 or warmup < 0:
        raise ValueError(f"interleaved_samples: need repeats >= 1 and warmup >= 0, got {repeats}, {warmup}")
    names = list(fns)
    for _ in range(warmup):
        for name in names:
            time_call(fns[name], device)
    samples: dict[str, list[float]] = {name: [] for name in names}
    for round_index in range(repeats):
        order = names if round_index % 2 == 0 else names[::-1]
        for name in order:
            samples[name].append(time_call(fns[name], device))
    return samples


def _quantile(sorted_values: Sequence[float], q: float) -> float:
    """Linear-interpolation quantile of already sorted values."""
    if len(sorted_values) == 1:
        return sorted_values[0]
    position = q * (len(sorted_values) - 1)
    low = int(position)
    high = min(low + 1, len(sorted_values) - 1)
    return sorted_values[low] + (sorted_values[high] - sorted_values[low]) * (position - low)


def summarize(seconds: Sequence[float], scale: float = 1000.0) -> dict[str, float | int]:
    """Median, quartiles, IQR, min, mean of samples (``scale`` 1000 turns seconds into milliseconds)."""
    if not seconds:
        raise ValueError("summarize: no samples")
    values = sorted(float(s) * scale for s in seconds)
    q1, q3 = _quantile(values, 0.25), _quantile(values, 0.75)
    return {
        "median": statistics.median(values),
        "q1": q1,
        "q3": q3,
        "iqr": q3 - q1,
        "min": values[0],
        "max": values[-1],
        "mean": statistics.fmean(values),
        "n": len(values),
    }
