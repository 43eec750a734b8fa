"""LFPDataModule: documented batch shapes, splits by town/route, determinism, drop-in datasets."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from lfp_lightning.core.structures import LFPBatch
from lfp_lightning.data import LFPDataModule, LFPDataset
from synthetic import write_dataset


@pytest.fixture(scope="module")
def dataset_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("data")
    write_dataset(root, towns=("a", "b", "c"), routes_per_town=2, frames=2, splits={"val": ["b"], "test": ["c"]})
    return root


def test_batches_have_documented_shapes(dataset_dir: Path) -> None:
    dm = LFPDataModule(dataset_dir, batch_size=3)
    dm.setup("fit")
    batch = next(iter(dm.train_dataloader()))
    assert isinstance(batch, LFPBatch)
    batch.validate()
    s, labels = batch.sensors, batch.labels
    assert labels is not None
    assert s.images.shape == (3, 4, 3, 32, 64) and s.images.dtype == torch.uint8
    assert s.intrinsics.shape == (3, 4, 3, 3) and s.extrinsics.shape == (3, 4, 4, 4)
    assert s.lidar.shape[0] == 3 and s.lidar.shape[2] == 4 and s.lidar.shape[1] == int(s.lidar_counts.max())
    assert s.target_point.shape == (3, 2) and s.ego_speed.shape == (3,)
    assert labels.lanes.points.shape == (3, 4, 2, 4, 3)
    assert labels.lanes.valid.shape == (3, 4) and labels.signal.dtype == torch.long


def test_splits_follow_dataset_json_towns(dataset_dir: Path) -> None:
    dm = LFPDataModule(dataset_dir)
    dm.setup("fit")
    assert dm.split_routes == {
        "train": ["route_0000", "route_0001"],
        "val": ["route_0002", "route_0003"],
        "test": ["route_0004", "route_0005"],
    }
    explicit = LFPDataModule(dataset_dir, splits={"train": ["a", "route_0002"], "test": ["c"]})
    explicit.setup("fit")
    assert explicit.split_routes["train"] == ["route_0000", "route_0001", "route_0002"]
    assert explicit.split_routes["val"] == []
    with pytest.raises(ValueError, match="the 'val' split is empty"):
        explicit.val_dataloader()
    with pytest.raises(ValueError, match=r"\['nowhere'\] are neither route names nor towns"):
        LFPDataModule(dataset_dir, splits={"val": ["nowhere"]}).setup("fit")
    with pytest.raises(ValueError, match="in both"):
        LFPDataModule(dataset_dir, splits={"train": ["a"], "val": ["a"]}).setup("fit")


def _all_batches(dm: LFPDataModule) -> list[LFPBatch]:
    dm.setup("fit")
    return list(dm.train_dataloader())


def test_same_seed_same_batches(dataset_dir: Path) -> None:
    splits = {"train": ["a", "b", "c"]}
    first = _all_batches(LFPDataModule(dataset_dir, batch_size=2, seed=7, splits=splits))
    second = _all_batches(LFPDataModule(dataset_dir, batch_size=2, seed=7, splits=splits))
    other = _all_batches(LFPDataModule(dataset_dir, batch_size=2, seed=8, splits=splits))
    assert len(first) == len(second) == 6
    for a, b in zip(first, second, strict=True):
        assert torch.equal(a.sensors.images, b.sensors.images) and torch.equal(a.sensors.lidar, b.sensors.lidar)
    assert any(not torch.equal(a.sensors.images, b.sensors.images) for a, b in zip(first, other, strict=True))


def test_random_split_is_seeded(tmp_path: Path) -> None:
    write_dataset(tmp_path, towns=tuple("abcdefghij"), frames=1)
    a = LFPDataModule(tmp_path, seed=1, val_fraction=0.2, test_fraction=0.2)
    b = LFPDataModule(tmp_path, seed=1, val_fraction=0.2, test_fraction=0.2)
    a.setup("fit")
    b.setup("fit")
    assert a.split_routes == b.split_routes
    assert [len(a.split_routes[k]) for k in ("train", "val", "test")] == [6, 2, 2]


def test_workers_and_pin_memory_options(dataset_dir: Path) -> None:
    dm = LFPDataModule(dataset_dir, batch_size=2, num_workers=1, pin_memory=False)
    dm.setup("fit")
    loader = dm.val_dataloader()
    assert loader.num_workers == 1
    assert len(list(loader)) == 2


def test_user_dataset_drop_in(dataset_dir: Path) -> None:
    class MyFrames(torch.utils.data.Dataset[LFPBatch]):
        """A user's own dataset: anything that yields LFPBatch items of batch size 1."""

        def __init__(self) -> None:
            self.inner = LFPDataset(dataset_dir)

        def __len__(self) -> int:
            return 3

        def __getitem__(self, i: int) -> LFPBatch:
            return self.inner[i]

    dm = LFPDataModule(train_dataset=MyFrames(), batch_size=3)
    dm.setup("fit")
    batch = next(iter(dm.train_dataloader()))
    assert batch.batch_size == 3
    with pytest.raises(ValueError, match="needs data_dir or at least one"):
        LFPDataModule()


def test_checkpointed_hyper_parameters_are_plain_data(dataset_dir: Path, tmp_path: Path) -> None:
    datamodule = LFPDataModule(Path(dataset_dir), batch_size=1)
    assert datamodule.hparams["data_dir"] == str(dataset_dir)
    torch.save({"datamodule_hyper_parameters": dict(datamodule.hparams)}, tmp_path / "h.pt")
    loaded = torch.load(tmp_path / "h.pt", weights_only=True)  # what LFPModule checkpoints are opened with
    assert loaded["datamodule_hyper_parameters"]["data_dir"] == str(dataset_dir)


@pytest.mark.parametrize(("val", "test"), [(-0.1, 0.1), (0.6, 0.5)])
def test_bad_split_fractions_are_rejected(dataset_dir: Path, val: float, test: float) -> None:
    with pytest.raises(ValueError, match="val_fraction / test_fraction"):
        LFPDataModule(dataset_dir, val_fraction=val, test_fraction=test)
