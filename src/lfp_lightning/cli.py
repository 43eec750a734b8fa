"""The ``lfp`` command line.

``lfp fit|validate|test|predict`` go to LightningCLI (``lfp_lightning.lightning_cli``);
the other subcommands are plain argparse programs, each ``main(argv) -> int``
in the module named below, imported only when used so that ``lfp --help``
stays fast.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Sequence

LIGHTNING_SUBCOMMANDS = ("fit", "validate", "test", "predict")

# subcommand -> ("module:function", one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "quickstart": ("lfp_lightning.quickstart:main", "generate SimTown data, train tiny LFP, test, print metrics"),
    "generate": ("lfp_lightning.simtown.cli:generate_main", "generate a SimTown dataset (format v1)"),
    "show": ("lfp_lightning.simtown.cli:show_main", "render one frame: cameras with GT lanes + BEV"),
    "bench": ("lfp_lightning.bench.cli:main", "efficiency benchmarks (latency, feature counts, pillars)"),
    "evaluate": ("lfp_lightning.closed_loop.cli:main", "closed-loop evaluation in SimTown (leaderboard scoring)"),
    "baseline": ("lfp_lightning.baseline:main", "score a constant per-slot prior with the same metrics"),
    "export": ("lfp_lightning.export:main", "shrink a training checkpoint to weights + hyper-parameters"),
}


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


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``lfp`` console script."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help"):
        print(_usage())
        return 0 if args else 2
    command, rest = args[0], args[1:]
    if command in LIGHTNING_SUBCOMMANDS:
        return int(_resolve("lfp_lightning.lightning_cli:main")(args) or 0)
    if command not in COMMANDS:
        print(f"lfp: unknown command {command!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    return int(_resolve(COMMANDS[command][0])(rest) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
