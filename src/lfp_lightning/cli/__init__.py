"""The ``lfp`` command line.

``lfp fit|validate|test|predict`` go to LightningCLI (``lfp_lightning.cli.lightning_cli``);
the other subcommands are plain argparse programs, each ``main(argv) -> int``
in the module named below, imported only when used so that ``lfp --help``
stays fast.

Errors of the user's making — a bad value, a missing or corrupt file, a
diverging run (``ValueError``, ``OSError``, ``FloatingPointError``,
Lightning's ``MisconfigurationException``) — end the command with one line
``lfp <command>: error: ...`` on stderr and exit status 2; set ``LFP_DEBUG=1``
for the traceback. Anything else is a bug and keeps its traceback.

A command that needs an optional extra (``SIMTOWN_COMMANDS``: SUMO, Panda3D,
embree, PyAV) checks for it before it starts, and an optional module found
missing later (``lfp_lightning.core.extras.EXTRA_OF``) is a user error too: one line
naming ``pip install 'lfp-lightning[simtown]'``, exit status 2.
"""

from __future__ import annotations

import importlib
import os
import sys
from collections.abc import Callable, Sequence

from lfp_lightning.core import extras

LIGHTNING_SUBCOMMANDS = ("fit", "validate", "test", "predict")

# subcommand -> ("module:function", one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "quickstart": ("lfp_lightning.cli.quickstart:main", "generate SimTown data, train tiny LFP, test, print metrics"),
    "generate": ("lfp_lightning.simtown.cli:generate_main", "generate a SimTown dataset (format v1)"),
    "show": ("lfp_lightning.simtown.cli:show_main", "render one frame: cameras with GT lanes + BEV"),
    "bench": ("lfp_lightning.bench.cli:main", "efficiency benchmarks (latency, feature counts, pillars)"),
    "evaluate": ("lfp_lightning.closed_loop.cli:main", "closed-loop evaluation in SimTown (leaderboard scoring)"),
    "baseline": ("lfp_lightning.training.baseline:main", "score a constant per-slot prior with the same metrics"),
    "export": ("lfp_lightning.cli.export:main", "shrink a training checkpoint to weights + hyper-parameters"),
}
# the commands that drive SimTown: they need the ``simtown`` extra
SIMTOWN_COMMANDS = frozenset({"quickstart", "generate", "show", "evaluate"})
# numpy's OpenBLAS starts its threads when numpy loads, and a started thread spins for about 0.1 s of CPU
# before it sleeps (again after every product it helps with); SimTown's products are small (32k beams x 3), so
# its commands, and the generator's workers that inherit the environment, keep numpy's BLAS on one thread,
# unless OPENBLAS_NUM_THREADS is set already
SIMTOWN_BLAS_THREADS = "1"


def _usage() -> str:
    lines = ["usage: lfp <command> [options]", "", "commands:"]
    for name in LIGHTNING_SUBCOMMANDS:
        lines.append(f"  {name:<11} LightningCLI {name} (see lfp {name} --help)")
    for name, (_, help_text) in COMMANDS.items():
        lines.append(f"  {name:<11} {help_text}")
    return "\n".join(lines)


def _resolve(target: str):  # type: ignore[no-untyped-def]
    module_name, function_name = target.split(":")
    return getattr(importlib.import_module(module_name), function_name)


def _user_errors() -> tuple[type[BaseException], ...]:
    errors: list[type[BaseException]] = [ValueError, OSError, FloatingPointError]
    lightning = sys.modules.get("lightning.fabric.utilities.exceptions")
    if lightning is not None:
        errors.append(lightning.MisconfigurationException)
    return tuple(errors)


_PACKAGE_DIR = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))  # lfp_lightning/, above cli/


def _raised_here(err: BaseException) -> bool:
    """Whether ``err`` was raised by this package's code (its traceback's innermost frame is in it)."""
    tb = err.__traceback__
    while tb is not None and tb.tb_next is not None:
        tb = tb.tb_next
    return tb is not None and os.path.abspath(tb.tb_frame.f_code.co_filename).startswith(_PACKAGE_DIR + os.sep)


def _root_cause(err: BaseException) -> BaseException:
    """The user error of ``err``'s cause chain to report: the outermost one this package raised (its message
    names the file or option: a ``DatasetFormatError`` raised from PIL's ``OSError``), else the innermost one
    (jsonargparse and Lightning wrap a constructor's own message in theirs)."""
    errors, seen = _user_errors(), {id(err)}

    def below(error: BaseException) -> BaseException | None:  # ``raise ... from None`` hides the context
        return error.__cause__ or (None if error.__suppress_context__ else error.__context__)

    if isinstance(err, errors) and _raised_here(err):
        return err
    cause = below(err)
    while cause is not None and id(cause) not in seen:
        seen.add(id(cause))
        if isinstance(cause, errors):
            err = cause
            if _raised_here(cause):
                return cause
        cause = below(cause)
    return err


def _error_line(command: str, err: BaseException, prog: str | None = None) -> int:
    """Print ``err`` as one line ``lfp <command>: error: ...`` (or ``<prog>: error: ...``) on stderr; return 2."""
    lines = str(err).strip().splitlines() or [type(err).__name__]
    more = " ..." if len(lines) > 1 else ""
    why = f" ({type(err).__name__}; LFP_DEBUG=1 shows the traceback)"
    if isinstance(err, extras.MissingExtraError):  # the line ends with its pip install command
        why = ""
    print(f"{prog or f'lfp {command}'}: error: {lines[0]}{more}{why}", file=sys.stderr)
    return 2


def run_command(
    command: str, function: Callable[[list[str]], int | None], args: list[str], prog: str | None = None
) -> int:
    """``function(args)`` as an exit status; a user error becomes one line on stderr and status 2.

    A missing module of an optional extra is a user error: the line names the extra's ``pip install``.
    The line starts ``lfp <command>: error:``, or ``<prog>: error:`` (the sweep drivers).
    """
    if os.environ.get("LFP_DEBUG"):
        return int(function(args) or 0)
    try:
        return int(function(args) or 0)
    except _user_errors() as err:
        return _error_line(command, _root_cause(err), prog)
    except ImportError as err:
        if isinstance(err, extras.MissingExtraError):
            return _error_line(command, err, prog)
        extra = extras.extra_of(err)
        if extra is None:
            raise
        return _error_line(command, extras.missing_extra(extra, err), prog)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``lfp`` console script."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help"):
        print(_usage())
        return 0 if args else 2
    command, rest = args[0], args[1:]
    if command in LIGHTNING_SUBCOMMANDS:
        lightning_main = _resolve("lfp_lightning.cli.lightning_cli:main")
        # LightningCLI reads sys.argv itself when run as the console script (args given twice warns)
        return run_command(command, lambda given: lightning_main(None if argv is None else given), args)
    if command not in COMMANDS:
        print(f"lfp: error: unknown command {command!r} (lfp --help lists the commands)", file=sys.stderr)
        return 2
    if command in SIMTOWN_COMMANDS:
        try:  # before the module is imported: SimTown modules import SUMO, Panda3D, embree at the top
            extras.require("simtown", extras.SIMTOWN_REQUIRES)
        except extras.MissingExtraError as err:
            return _error_line(command, err)
        os.environ.setdefault("OPENBLAS_NUM_THREADS", SIMTOWN_BLAS_THREADS)
    return run_command(command, _resolve(COMMANDS[command][0]), rest)


def console_main() -> None:
    """The ``lfp`` console script: ``main()`` and exit with its status (the opt-in CPU kernels, and with them
    glibc's malloc keeping freed memory, when ``LFP_ACCEL=1``: ``lfp_lightning.accel``)."""
    from lfp_lightning import accel

    if accel.enabled():
        accel.enable()  # before anything large is allocated: every later tensor reuses freed pages
    try:
        status = main()
        sys.stdout.flush()
    except BrokenPipeError:  # ``lfp ... | head``: the reader left; end quietly, as Unix tools do
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # Python's exit flush must not fail again
        status = 1
    sys.exit(status)
