"""DDP: metrics synced over 2 gloo processes on the CPU equal the single-process value over all the data.

The ranks are forked (``start_method="fork"``) so they reuse the imported
modules; importing torchmetrics anew in spawned ranks takes most of a minute on
a loaded 2-core machine. Each rank sets one intra-op thread before any tensor op.
"""

from __future__ import annotations

import math
from pathlib import Path

import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from lfp_lightning.metrics import default_metrics
from metrics_helpers import random_pair, road_pair

WORLD = 2


def _batches():
    """Five batches (uneven split over the ranks), mixing random lanes and road scenes."""
    return [random_pair(0, batch=3), road_pair(1, batch=2), random_pair(2, batch=2), road_pair(3, batch=3),
            road_pair(4, batch=1)]  # fmt: skip


def _compute(batches) -> dict[str, float]:
    metrics = default_metrics()
    for output, batch in batches:
        metrics.update(output, batch)
    return {k: float(v) for k, v in metrics.compute().items()}


def _worker(rank: int, init_file: str, out_dir: str) -> None:
    dist.init_process_group("gloo", init_method=f"file://{init_file}", rank=rank, world_size=WORLD)
    try:
        torch.set_num_threads(1)
        result = _compute(_batches()[rank::WORLD])
        torch.save(result, Path(out_dir) / f"rank{rank}.pt")
    finally:
        dist.destroy_process_group()


def test_synced_metrics_equal_single_process(tmp_path):
    mp.start_processes(
        _worker, args=(str(tmp_path / "init"), str(tmp_path)), nprocs=WORLD, join=True, start_method="fork"
    )
    expected = _compute(_batches())
    local = _compute(_batches()[0::WORLD])
    assert any(abs(local[k] - v) > 1e-6 for k, v in expected.items() if not math.isnan(v)), "shards must differ"
    for rank in range(WORLD):
        synced = torch.load(tmp_path / f"rank{rank}.pt")
        assert synced.keys() == expected.keys()
        for key, value in expected.items():
            assert math.isclose(synced[key], value, rel_tol=1e-9, abs_tol=1e-12) or (
                math.isnan(value) and math.isnan(synced[key])
            ), (rank, key, synced[key], value)
