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

import math
import os
import re
import shutil
import sys
import warnings
from collections.abc import Sequence
from contextlib import ExitStack
from pathlib import Path
from typing import Any, NoReturn

from jsonargparse import Namespace
from lightning.pytorch import LightningDataModule, Trainer
from lightning.pytorch.callbacks import ModelCheckpoint, TQDMProgressBar
from lightning.pytorch.cli import ArgsType, LightningArgumentParser, LightningCLI
from lightning.pytorch.plugins.io import TorchCheckpointIO

from lfp_lightning.callbacks.line_progress import LineProgressBar
from lfp_lightning.core.checkpoint_io import AtomicCheckpointIO
from lfp_lightning.core.folder_lock import LOCK_NAME, hold_folder
from lfp_lightning.core.progress import is_terminal
from lfp_lightning.core.trusted import check_checkpoint_classes
from lfp_lightning.metrics import report_metrics
from lfp_lightning.training.module import LFPModule

__all__ = ["LFPArgumentParser", "LFPLightningCLI", "main"]

# lines of a jsonargparse message that say nothing about what was wrong
_UNION_NOISE = re.compile(
    r"^(Does not validate against any of the Union subtypes|Subtypes:|Errors:|Given value type:|Given value:|"
    r"- Expected a <class 'NoneType'>)"
)
_SUBCOMMANDS = ("fit", "validate", "test", "predict")
# ``--ckpt_path`` values Lightning resolves itself rather than reading a file
_CKPT_PATH_WORDS = ("last", "best", "hpc", "registry")
# Lightning's warning when ``ckpt_path="last"`` finds nothing; it then trains from scratch
_NO_LAST_CHECKPOINT = r".*ckpt_path=\"last\"\) is set, but there is no last checkpoint available"


def one_line_parser_error(message: str) -> str:
    """A jsonargparse error message (often nested over many lines for a ``class_path`` union) as one line."""
    lines = [line.strip() for line in message.strip().splitlines()]
    kept = [line for line in lines if line and not _UNION_NOISE.match(line)]
    text = " ".join(kept) or message.strip()
    return text if len(text) <= 400 else text[:397] + "..."


class LFPArgumentParser(LightningArgumentParser):
    """Lightning's parser, whose errors are one line ``lfp <command>: error: ...`` on stderr and exit status 2
    (jsonargparse prints the whole usage, tens of lines, and a nested message); ``LFP_DEBUG=1`` keeps its own."""

    def error(self, message: str, ex: Exception | None = None) -> NoReturn:
        if not self.exit_on_error or os.environ.get("LFP_DEBUG"):
            super().error(message, ex)
        words = self.prog.replace(" [options]", "").split()
        command = f"lfp {words[-1]}" if words and words[-1] in _SUBCOMMANDS else "lfp"
        help_hint = f"{command} --help" if command != "lfp" else "lfp fit --help"
        print(f"{command}: error: {one_line_parser_error(message)} (see {help_hint})", file=sys.stderr)
        self.exit(2)


class LFPLightningCLI(LightningCLI):
    """LightningCLI with LFP defaults (configs overwrite their saved copy in the log folder).

    A ``--ckpt_path`` checkpoint's hyper-parameters are read into the config (Lightning's behaviour) only
    after their class paths passed ``lfp_lightning.core.trusted``.

    Resuming: every ``ModelCheckpoint`` keeps ``last.ckpt`` (``save_last`` is switched on where a config left it
    off; one without ``dirpath`` writes to ``<trainer.default_root_dir>/checkpoints``, not to a new
    ``lightning_logs/version_N`` each run), so ``--ckpt_path last`` resumes any config; with no last checkpoint
    it is an error, not a fresh start.
    Checkpoints are written by ``AtomicCheckpointIO`` (temp file in their folder, fsync, rename) unless a
    ``trainer.plugins`` entry brings another ``CheckpointIO``. When stderr is not a terminal, Lightning's tqdm bar
    is replaced by ``LineProgressBar`` (a line every 15 s, one per validation).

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

    def before_instantiate_classes(self) -> None:
        """Refuse trainer values that Lightning takes silently (a negative ``gradient_clip_val`` clips nothing)."""
        subcommand = self.config.get("subcommand")
        config = self.config[subcommand] if subcommand else self.config
        clip = config.get("trainer.gradient_clip_val")
        if clip is not None and not (math.isfinite(float(clip)) and float(clip) >= 0):
            raise ValueError(f"trainer.gradient_clip_val: expected a finite value >= 0 (or null), got {clip}")

    def instantiate_trainer(self, **kwargs: Any) -> Trainer:
        """Lightning's trainer, with ``last.ckpt`` kept by every checkpoint callback and atomic checkpoint files."""
        trainer = super().instantiate_trainer(**kwargs)
        for callback in trainer.checkpoint_callbacks:
            if not isinstance(callback, ModelCheckpoint):
                continue
            if not callback.save_last:  # keep a config's own True or "link"
                callback.save_last = True
            if callback.dirpath is None:  # Lightning's default: a new lightning_logs/version_N each run
                callback.dirpath = os.path.realpath(Path(trainer.default_root_dir) / "checkpoints")
        if type(trainer.strategy.checkpoint_io) is TorchCheckpointIO:
            trainer.strategy.checkpoint_io = AtomicCheckpointIO()
        bar = trainer.progress_bar_callback
        if type(bar) is TQDMProgressBar and not is_terminal():  # a log file gets lines, not \r redraws
            trainer.callbacks[trainer.callbacks.index(bar)] = LineProgressBar()
        return trainer

    def _run_subcommand(self, subcommand: str) -> None:
        """Run ``subcommand``; ``--ckpt_path last`` with no last checkpoint is an error naming where it looked.
        ``fit`` holds the lock of each checkpoint folder (``lfp_lightning.core.folder_lock``) while it trains. A run
        that fails before its first optimiser step removes the log folders it created (``lightning_logs/...``)."""
        created = self._missing_log_folders()
        try:
            self._run_locked(subcommand)
        except BaseException:
            if self.trainer.global_step == 0:
                _remove_folders_without_checkpoints(created)
            raise

    def _missing_log_folders(self) -> list[Path]:
        """The loggers' folders (version folder, its parents) that do not exist yet."""
        missing: list[Path] = []
        for logger in self.trainer.loggers:
            for name in ("log_dir", "root_dir", "save_dir"):
                value = getattr(logger, name, None)
                path = Path(value) if isinstance(value, (str, os.PathLike)) else None
                while path is not None and not path.exists() and path != path.parent:
                    missing.append(path)  # and each parent the logger's mkdir would make
                    path = path.parent
        return missing

    def _run_locked(self, subcommand: str) -> None:
        with warnings.catch_warnings(), ExitStack() as locks:
            warnings.filterwarnings("error", message=_NO_LAST_CHECKPOINT)
            if subcommand == "fit" and self.trainer.is_global_zero:  # one writer per checkpoint folder (DDP: rank 0)
                folders = {cb.dirpath for cb in self.trainer.checkpoint_callbacks if getattr(cb, "dirpath", None)}
                for folder in sorted(folders):
                    locks.enter_context(hold_folder(folder, "lfp fit"))
                    if [p.name for p in Path(folder).iterdir()] == [LOCK_NAME]:  # only the lock: not "not empty"
                        pattern = f"Checkpoint directory {re.escape(str(folder))} exists and is not empty"
                        warnings.filterwarnings("ignore", message=pattern)
            try:
                super()._run_subcommand(subcommand)
            except UserWarning as warning:
                if not re.match(_NO_LAST_CHECKPOINT, str(warning)):
                    raise
                folders = sorted({str(cb.dirpath) for cb in self.trainer.checkpoint_callbacks if cb.dirpath})
                where = ", ".join(folders) if folders else "the checkpoint folder"
                raise FileNotFoundError(
                    f"--ckpt_path last: no last.ckpt in {where}; nothing to resume (leave out --ckpt_path to start)"
                ) from None

    def _parse_ckpt_path(self) -> None:
        """Lightning's: read a ``--ckpt_path`` checkpoint's hyper-parameters into the model's config. Here they are
        read by ``check_checkpoint_classes``: only trusted class paths, and those at a module's old home rewritten
        to where the class is now (``core.trusted.MOVED_CLASS_PATHS``), before the parser imports any."""
        subcommand = self.config.get("subcommand")
        ckpt_path = self.config[subcommand].get("ckpt_path") if subcommand else None
        if ckpt_path and str(ckpt_path).split(":")[0] not in _CKPT_PATH_WORDS and not Path(ckpt_path).is_file():
            # before the data module or the model is set up: a mistyped path must not wait for them to fail first
            raise FileNotFoundError(f"--ckpt_path: checkpoint file not found: {ckpt_path}")
        if not (ckpt_path and Path(ckpt_path).is_file()):
            return
        hparams = dict(check_checkpoint_classes(ckpt_path))
        hparams.pop("_instantiator", None)
        if not hparams:
            return
        if "_class_path" in hparams:
            hparams = {"class_path": hparams.pop("_class_path"), "dict_kwargs": hparams}
        try:
            self.config = self.parser.parse_object({subcommand: {"model": hparams}}, self.config)
        except SystemExit:
            sys.stderr.write("Parsing of ckpt_path hyperparameters failed!\n")
            raise

    def after_test(self) -> None:
        trainer = self.trainer
        results = {k: float(v) for k, v in trainer.callback_metrics.items() if k.startswith("test_")}
        folder = Path(trainer.log_dir or trainer.default_root_dir)  # on every process: log_dir is a broadcast
        if not trainer.is_global_zero:
            return
        report_metrics(results, folder / "test_metrics.json", title="lfp test")


def _remove_folders_without_checkpoints(folders: Sequence[Path]) -> None:
    """Remove each of ``folders`` (made by this run) that exists and holds no ``.ckpt`` file, deepest first."""
    for folder in sorted(set(folders), key=lambda path: len(path.parts), reverse=True):
        if folder.is_dir() and not any(folder.rglob("*.ckpt")):
            shutil.rmtree(folder, ignore_errors=True)


def main(argv: Sequence[str] | None = None) -> int:
    """Run LightningCLI on ``argv`` (starting at the subcommand); return the exit status."""
    try:
        LFPLightningCLI(
            LFPModule,
            LightningDataModule,
            subclass_mode_data=True,
            parser_class=LFPArgumentParser,
            args=None if argv is None else list(argv),
            save_config_kwargs={"overwrite": True},
            auto_configure_optimizers=False,
        )
    except SystemExit as exc:
        code = exc.code
        return code if isinstance(code, int) else (0 if code is None else 1)
    return 0
