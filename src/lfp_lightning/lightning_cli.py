"""``lfp fit|validate|test|predict``: LightningCLI over ``LFPModule`` and any ``LightningDataModule``.

The model is always ``LFPModule``; its components (``net`` and the parts
inside it, ``loss``, ``metrics``) are chosen with ``class_path`` in YAML, so
an ablation is a config file (``configs/variants/{A,B,C,D}.yaml``) laid over
a base config (``configs/tiny.yaml``, ``configs/paper.yaml``)::

    lfp fit --config configs/tiny.yaml --config configs/variants/C.yaml
    lfp fit --config configs/tiny.yaml --print_config

The data is any ``LightningDataModule`` given by ``data.class_path``
(``lfp_lightning.data.LFPDataModule`` in the shipped configs).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from jsonargparse import Namespace
from lightning.pytorch import LightningDataModule
from lightning.pytorch.cli import ArgsType, LightningArgumentParser, LightningCLI

from lfp_lightning.metrics import report_metrics
from lfp_lightning.module import LFPModule
from lfp_lightning.trusted import check_checkpoint_classes

__all__ = ["LFPLightningCLI", "main"]


class LFPLightningCLI(LightningCLI):
    """LightningCLI with LFP defaults (configs overwrite their saved copy in the log folder).

    A ``--ckpt_path`` checkpoint's hyper-parameters are read into the config (Lightning's behaviour) only
    after their class paths passed ``lfp_lightning.trusted``.

    After ``lfp test`` the test metrics are printed as one table and written
    to ``<log dir>/test_metrics.json`` (atomically), by the global-zero process only under DDP.
    """

    def parse_arguments(self, parser: LightningArgumentParser, args: ArgsType) -> None:
        """Parse ``args`` (``None``: ``sys.argv``) into ``self.config``.

        Lightning's version warns when ``args`` is given while ``sys.argv`` holds arguments too, taking that for
        a mistake; ``main(argv)`` gives ``args`` only when it is called in process (tests, notebooks, scripts),
        whose ``sys.argv`` belongs to the host program, and passes ``None`` from the ``lfp`` console script.
        """
        if isinstance(args, (dict, Namespace)):
            self.config = parser.parse_object(args)
        else:
            self.config = parser.parse_args(args)

    def _parse_ckpt_path(self) -> None:
        subcommand = self.config.get("subcommand")
        ckpt_path = self.config[subcommand].get("ckpt_path") if subcommand else None
        if ckpt_path and Path(ckpt_path).is_file():
            check_checkpoint_classes(ckpt_path)
        super()._parse_ckpt_path()

    def after_test(self) -> None:
        trainer = self.trainer
        results = {k: float(v) for k, v in trainer.callback_metrics.items() if k.startswith("test_")}
        folder = Path(trainer.log_dir or trainer.default_root_dir)  # on every process: log_dir is a broadcast
        if not trainer.is_global_zero:
            return
        report_metrics(results, folder / "test_metrics.json", title="lfp test")


def main(argv: Sequence[str] | None = None) -> int:
    """Run LightningCLI on ``argv`` (starting at the subcommand); return the exit status."""
    try:
        LFPLightningCLI(
            LFPModule,
            LightningDataModule,
            subclass_mode_data=True,
            args=None if argv is None else list(argv),
            save_config_kwargs={"overwrite": True},
            auto_configure_optimizers=False,
        )
    except SystemExit as exc:
        code = exc.code
        return code if isinstance(code, int) else (0 if code is None else 1)
    return 0
