"""``LFPDataModule``: train/val/test/predict loaders over a format-v1 dataset.

Splits are by town or by route name. They come, in this order of precedence,
from the ``splits`` argument, from ``dataset.json``'s ``splits``, or from a
seeded shuffle of the routes (``val_fraction`` / ``test_fraction``). A user's
own ``torch.utils.data.Dataset`` objects that yield ``LFPBatch`` items may be
passed instead of a folder (the drop-in contract, see the README).
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import numpy as np
from lightning.fabric.utilities.distributed import DistributedSamplerWrapper
from lightning.pytorch import LightningDataModule
from torch.utils.data import DataLoader, Dataset, Sampler

from lfp_lightning.core.structures import LFPBatch, collate_frames
from lfp_lightning.data.dataset import LFPDataset
from lfp_lightning.data.format import BevRange, DatasetInfo, read_dataset_info

__all__ = ["SPLITS", "EpochShuffleSampler", "LFPDataModule", "resolve_splits"]

SPLITS = ("train", "val", "test")


def _check_fractions(val_fraction: float, test_fraction: float) -> None:
    if not (val_fraction >= 0.0 and test_fraction >= 0.0 and val_fraction + test_fraction <= 1.0):
        raise ValueError(
            f"val_fraction / test_fraction: need two shares >= 0 that sum to <= 1, got {val_fraction} / {test_fraction}"
        )


def resolve_splits(
    info: DatasetInfo,
    splits: Mapping[str, Sequence[str]] | None = None,
    val_fraction: float = 0.1,
    test_fraction: float = 0.1,
    seed: int = 0,
) -> dict[str, list[str]]:
    """Route names of each split. Split entries may name towns or routes.

    Routes not named by an explicit ``train`` entry go to train when the
    split lists only ``val``/``test``. Raises ``ValueError`` for unknown names
    or a route in two splits, ``DatasetFormatError`` for a dataset still being generated.
    """
    info.require_finished()
    _check_fractions(val_fraction, test_fraction)
    routes = [r["name"] for r in info.routes]
    towns = {r["name"]: r.get("town") for r in info.routes}
    chosen = splits if splits is not None else info.splits
    if chosen is None:
        order = np.random.default_rng(seed).permutation(len(routes))
        n_test, n_val = _split_sizes(len(routes), val_fraction, test_fraction)
        shuffled = [routes[i] for i in order]
        return {
            "test": sorted(shuffled[:n_test]),
            "val": sorted(shuffled[n_test : n_test + n_val]),
            "train": sorted(shuffled[n_test + n_val :]),
        }
    unknown_keys = set(chosen) - set(SPLITS)
    if unknown_keys:
        raise ValueError(f"splits: unknown split names {sorted(unknown_keys)} (known: {list(SPLITS)})")
    result: dict[str, list[str]] = {}
    for split in SPLITS:
        names = list(chosen.get(split, []))
        unknown = [n for n in names if n not in towns and n not in set(towns.values())]
        if unknown:
            raise ValueError(f"splits[{split!r}]: {unknown} are neither route names nor towns of {info.root}")
        result[split] = [r for r in routes if r in names or towns[r] in names]
    if "train" not in chosen:
        taken = set(result["val"]) | set(result["test"])
        result["train"] = [r for r in routes if r not in taken]
    seen: dict[str, str] = {}
    for split, members in result.items():
        for route in members:
            if route in seen:
                raise ValueError(f"splits: route {route!r} is in both {seen[route]!r} and {split!r}")
            seen[route] = split
    return result


def _split_sizes(n: int, val_fraction: float, test_fraction: float) -> tuple[int, int]:
    """``(n_test, n_val)`` of a random split of ``n`` routes: the rounded shares, but at least one route for a
    split whose fraction is > 0 while the training split keeps one (a few routes still validate)."""
    n_test, n_val = round(test_fraction * n), round(val_fraction * n)
    if val_fraction > 0 and n_val == 0 and n - n_test >= 2:
        n_val = 1
    if test_fraction > 0 and n_test == 0 and n - n_val >= 2:
        n_test = 1
    return n_test, n_val


class EpochShuffleSampler(Sampler[int]):
    """A fresh permutation of ``range(size)`` each epoch, a function of ``(seed, epoch)`` alone.

    Lightning calls ``set_epoch`` before every training epoch, so a run resumed
    from a checkpoint at epoch ``e`` draws epoch ``e``'s order, the same as
    the uninterrupted run (a shuffling ``DataLoader`` with a seeded generator
    would restart from epoch 0's order).

    Under DDP, ``LFPDataModule`` deals this order out to the processes in turn
    (process ``r`` of ``N`` takes positions ``r, r + N, ...``), so optimiser
    step ``k`` of ``N`` processes with batches of ``b`` sees the frames of step
    ``k`` of one process with batches of ``N*b``.
    """

    def __init__(self, size: int, seed: int = 0) -> None:
        if size < 0:
            raise ValueError(f"EpochShuffleSampler: size must be >= 0, got {size}")
        self.size, self.seed, self.epoch = size, int(seed), 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return self.size

    def __iter__(self) -> Iterator[int]:
        order = np.random.default_rng([self.seed, self.epoch]).permutation(self.size)
        return iter(order.tolist())


class LFPDataModule(LightningDataModule):
    """Loaders of ``LFPBatch`` batches for Lightning.

    Args:
        data_dir: format-v1 dataset folder (or None when datasets are given).
        batch_size: frames per batch.
        num_workers: DataLoader worker processes.
        pin_memory: pin host memory for faster GPU transfer.
        seed: seed of the route split (when random) and of the train shuffle.
        splits: ``{"train"|"val"|"test": [town or route, ...]}``, overriding dataset.json's.
        val_fraction, test_fraction: shares of routes for a random split.
        predict_split: which split ``predict_dataloader`` serves.
        train_dataset, val_dataset, test_dataset: user datasets yielding ``LFPBatch``
            (used instead of ``data_dir`` for the splits they are given for).
    """

    def __init__(
        self,
        data_dir: str | os.PathLike[str] | None = None,
        batch_size: int = 2,
        num_workers: int = 0,
        pin_memory: bool = False,
        seed: int = 0,
        splits: dict[str, list[str]] | None = None,
        val_fraction: float = 0.1,
        test_fraction: float = 0.1,
        predict_split: str = "test",
        train_dataset: Dataset[LFPBatch] | None = None,
        val_dataset: Dataset[LFPBatch] | None = None,
        test_dataset: Dataset[LFPBatch] | None = None,
    ) -> None:
        super().__init__()
        if batch_size <= 0 or num_workers < 0:
            raise ValueError(f"batch_size must be > 0 and num_workers >= 0, got {batch_size}, {num_workers}")
        _check_fractions(val_fraction, test_fraction)
        if predict_split not in SPLITS:
            raise ValueError(f"predict_split must be one of {SPLITS}, got {predict_split!r}")
        given = {"train": train_dataset, "val": val_dataset, "test": test_dataset}
        if data_dir is None and all(d is None for d in given.values()):
            raise ValueError("LFPDataModule needs data_dir or at least one of train/val/test_dataset")
        self.save_hyperparameters(ignore=["train_dataset", "val_dataset", "test_dataset"])
        if data_dir is not None:  # plain data in checkpoints, which then open with torch.load(weights_only=True)
            self.hparams["data_dir"] = os.fspath(data_dir)
        self.data_dir = data_dir
        self.batch_size, self.num_workers, self.pin_memory, self.seed = batch_size, num_workers, pin_memory, seed
        self.splits, self.val_fraction, self.test_fraction = splits, val_fraction, test_fraction
        self.predict_split = predict_split
        self.datasets: dict[str, Dataset[Any] | None] = dict(given)
        self.split_routes: dict[str, list[str]] = {}
        self.bev_range: BevRange | None = None  # of the data_dir dataset, once set up (LFPModule checks it)
        self.n_points: int | None = None  # N_p of the data_dir dataset, once set up (LFPModule checks it)

    def setup(self, stage: str | None = None) -> None:
        if self.data_dir is None or all(d is not None for d in self.datasets.values()):
            return
        info = read_dataset_info(self.data_dir)
        self.bev_range = info.bev_range
        self.n_points = info.n_points
        self.split_routes = resolve_splits(info, self.splits, self.val_fraction, self.test_fraction, self.seed)
        for split in SPLITS:
            if self.datasets[split] is None and self.split_routes[split]:
                self.datasets[split] = LFPDataset(self.data_dir, self.split_routes[split])

    def _loader(self, split: str, shuffle: bool) -> DataLoader[LFPBatch]:
        dataset = self.datasets.get(split)
        if dataset is None:
            raise ValueError(
                f"LFPDataModule: the {split!r} split is empty (routes by split: {self.split_routes}); "
                "set `splits` or give a dataset for it"
            )
        sampler = self._train_sampler(len(dataset)) if shuffle else None  # type: ignore[arg-type]
        return DataLoader(
            dataset,
            batch_size=self.batch_size,
            sampler=sampler,
            num_workers=self.num_workers,
            pin_memory=self.pin_memory,
            collate_fn=collate_frames,
            persistent_workers=self.num_workers > 0,
        )

    def _train_sampler(self, size: int) -> Sampler[int]:
        """``EpochShuffleSampler``, sharded without a second shuffle under a parallel strategy (DDP).

        Lightning would wrap it in a ``DistributedSamplerWrapper(shuffle=True)`` that permutes the epoch's order
        again (seeded with the global seed), so that ``N`` processes would see other batches than one process with
        an ``N`` times larger batch. A ``DistributedSampler`` is left as it is by Lightning. As with Lightning's
        sampler, the order is padded with its first frames to a multiple of ``N``.
        """
        sampler = EpochShuffleSampler(size, self.seed)
        trainer = self.trainer
        kwargs = trainer.distributed_sampler_kwargs if trainer is not None else None
        connector = getattr(trainer, "_accelerator_connector", None)
        if not kwargs or not getattr(connector, "use_distributed_sampler", True):
            return sampler
        return DistributedSamplerWrapper(sampler, **{**kwargs, "shuffle": False})

    def train_dataloader(self) -> DataLoader[LFPBatch]:
        return self._loader("train", shuffle=True)

    def val_dataloader(self) -> DataLoader[LFPBatch]:
        return self._loader("val", shuffle=False)

    def test_dataloader(self) -> DataLoader[LFPBatch]:
        return self._loader("test", shuffle=False)

    def predict_dataloader(self) -> DataLoader[LFPBatch]:
        return self._loader(self.predict_split, shuffle=False)
