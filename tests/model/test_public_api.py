"""The top-level API a Lightning user expects, imported lazily."""

from __future__ import annotations

import subprocess
import sys

import lfp_lightning


def test_top_level_names_are_the_package_objects() -> None:
    from lfp_lightning.data.datamodule import LFPDataModule
    from lfp_lightning.model.net import LFPNet
    from lfp_lightning.training.loss import LFPLoss
    from lfp_lightning.training.module import LFPModule
    from lfp_lightning.variants import build

    assert lfp_lightning.LFPModule is LFPModule and lfp_lightning.LFPNet is LFPNet
    assert lfp_lightning.LFPDataModule is LFPDataModule and lfp_lightning.LFPLoss is LFPLoss
    assert lfp_lightning.build_variant is build
    assert set(lfp_lightning.__all__) <= set(dir(lfp_lightning))
    for name in lfp_lightning.__all__:
        assert getattr(lfp_lightning, name) is not None


def test_import_is_lazy() -> None:
    """``import lfp_lightning`` must not pull in torch or Lightning (``lfp --help`` stays fast)."""
    code = "import sys, lfp_lightning; print(sorted(m for m in ('torch', 'lightning') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_all_lists_exactly_the_lazy_names() -> None:
    assert set(lfp_lightning.__all__) == {"__version__", *lfp_lightning._EXPORTS, *lfp_lightning._RENAMED}
