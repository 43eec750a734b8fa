"""lfp-lightning: LFP lane-level camera-LiDAR fusion planning as a Lightning package.

Reference: "Efficient and Accurate End-to-End Lane-Level Planning via
Camera-LiDAR Fusion" (LFP), built on PHP's double-edge representation.

The public API is importable from the top level::

    from lfp_lightning import LFPModule, LFPNet, LFPDataModule, LFPLoss, build_variant

The ablation variants are a registry: ``VARIANTS`` (name -> ``Variant``), ``register_variant("E", Variant(...))``
adds one (``lfp_lightning.variants``).

Names are imported on first use, so ``import lfp_lightning`` (and ``lfp --help``) stays fast.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

# public name -> module that defines it
_EXPORTS = {
    "LFPModule": "lfp_lightning.training.module",
    "LFPNet": "lfp_lightning.model.net",
    "LFPDataModule": "lfp_lightning.data.datamodule",
    "LFPDataset": "lfp_lightning.data.dataset",
    "LFPLoss": "lfp_lightning.training.loss",
    "LFPBatch": "lfp_lightning.core.structures",
    "LFPOutput": "lfp_lightning.core.structures",
    "SensorBatch": "lfp_lightning.core.structures",
    "DrivingLabels": "lfp_lightning.core.structures",
    "ModelConfig": "lfp_lightning.variants",
    "VARIANTS": "lfp_lightning.variants",
    "Variant": "lfp_lightning.variants",
    "default_metrics": "lfp_lightning.metrics",
}
_RENAMED = {
    "build_variant": ("lfp_lightning.variants", "build"),
    "register_variant": ("lfp_lightning.variants", "register"),
}

__all__ = [
    "VARIANTS",
    "DrivingLabels",
    "LFPBatch",
    "LFPDataModule",
    "LFPDataset",
    "LFPLoss",
    "LFPModule",
    "LFPNet",
    "LFPOutput",
    "ModelConfig",
    "SensorBatch",
    "Variant",
    "__version__",
    "build_variant",
    "default_metrics",
    "register_variant",
]

if TYPE_CHECKING:
    from lfp_lightning.core.structures import DrivingLabels, LFPBatch, LFPOutput, SensorBatch
    from lfp_lightning.data.datamodule import LFPDataModule
    from lfp_lightning.data.dataset import LFPDataset
    from lfp_lightning.metrics import default_metrics
    from lfp_lightning.model.net import LFPNet
    from lfp_lightning.training.loss import LFPLoss
    from lfp_lightning.training.module import LFPModule
    from lfp_lightning.variants import VARIANTS, ModelConfig, Variant
    from lfp_lightning.variants import build as build_variant
    from lfp_lightning.variants import register as register_variant


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    if name in _RENAMED:
        module, attribute = _RENAMED[name]
        return getattr(importlib.import_module(module), attribute)
    raise AttributeError(f"module 'lfp_lightning' has no attribute {name!r}")


def __dir__() -> list[str]:
    return list(__all__)
