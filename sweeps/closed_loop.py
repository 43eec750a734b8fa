"""Paper Table I/V closed loop on SimTown: variants A–D trained, then driven with the reference agents.

``python -m sweeps.closed_loop [--profile smoke|full] [--data DIR] [--suite short|long] [--routes N]
[--workers W] [--perception-period N] [--references sumo expert] [--record DIR] [--out results]``

1. The dataset: ``--data`` or SimTown data generated for the profile
   (``sweeps.data.ensure_dataset``).
2. Each variant is trained (seed ``--seed``) exactly as ``sweeps.ablations``
   trains it, into the same run folder
   (``<out>/ablation_runs/<profile>/<variant>_seed<k>/``), which also keeps
   ``model.ckpt``; a run that already has both ``result.json`` and
   ``model.ckpt`` is reused, so the ablation and this table share their runs.
3. ``lfp evaluate``'s machinery drives every variant and the reference agents
   (``sumo``: SUMO's driver; ``expert``: the privileged route follower) over the
   same routes and traffic seeds, with the dataset's sensor rig, and writes
   ``<out>/closed_loop/<profile>_<suite>[_seed<k>]/`` (the seed when it is not 0; ``..._p<N>/`` with
   ``--perception-period N`` > 1: the variants' networks every N steps, the
   controller following the last plan in between): ``<row>.json``
   (leaderboard format), ``table.md`` and ``summary.json``.

The ``smoke`` profile is a plumbing check on 2 CPU cores: its networks see a
few dozen frames and do not learn to drive, so their rows measure nothing
about the method. Closed-loop numbers that can be compared with the paper's
need the ``full`` profile (a GPU, thousands of frames) and the whole suite.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from lfp_lightning.closed_loop.runner.evaluation import (
    REFERENCE_AGENTS,
    AgentSpec,
    EvaluationSetup,
    RouteSource,
    load_rig,
)
from lfp_lightning.closed_loop.runner.report import run_and_report
from lfp_lightning.closed_loop.runner.runner import RunnerConfig
from lfp_lightning.core.folder_lock import hold_folder
from lfp_lightning.variants import VARIANTS
from sweeps.ablations import run_dir_of, run_one
from sweeps.data import ensure_dataset
from sweeps.profiles import PROFILES, get_profile, with_budget

__all__ = ["build_parser", "main", "table_dir"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m sweeps.closed_loop", description=__doc__.split("\n\n")[0])
    parser.add_argument("--profile", choices=sorted(PROFILES), default="smoke", help="run sizes (default smoke)")
    parser.add_argument("--data", type=Path, default=None, help="format-v1 dataset (default: generate SimTown data)")
    parser.add_argument("--out", type=Path, default=Path("results"), help="output folder (default results/)")
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    parser.add_argument("--references", nargs="*", default=["sumo", "expert"], choices=sorted(REFERENCE_AGENTS))
    parser.add_argument("--suite", default="short", help="long | short | xml:ROUTES.xml (with --net)")
    parser.add_argument("--net", help="SUMO network of an xml: suite")
    parser.add_argument("--routes", type=int, default=None, help="only the first N routes of the suite")
    parser.add_argument("--workers", type=int, default=1, help="routes driven in parallel")
    parser.add_argument("--perception-period", type=int, default=1, metavar="N",
                        help="the variants run their network every N 20 Hz steps (default 1)")  # fmt: skip
    parser.add_argument("--seed", type=int, default=0, help="training seed and traffic seed")
    parser.add_argument("--max-epochs", type=int, default=None,
                        help="epochs a run (default: the profile's); runs go to <profile>-e<N>/")  # fmt: skip
    parser.add_argument("--traffic", type=float, default=10.0, help="background vehicles per lane-km")
    parser.add_argument("--max-steps", type=int, default=None, help="stop each route after this many steps")
    parser.add_argument("--record", default=None, help="videos: DIR/<row>/<route>.mp4")
    parser.add_argument("--no-wandb", action="store_true", help="CSV logging only while training")
    parser.add_argument("--force", action="store_true", help="retrain runs that already have a checkpoint")
    parser.add_argument("--resume", action="store_true", help="keep the routes already driven by the same rows")
    return parser


def table_dir(out: Path, profile: str, suite: str, seed: int, perception_period: int) -> Path:
    """``<out>/closed_loop/<profile>_<suite>[_seed<k>][_p<N>]/``: the seed when not 0, the period when not 1."""
    name = f"{profile}_{Path(suite).stem}" + (f"_seed{seed}" if seed else "")
    return out / "closed_loop" / (name + (f"_p{perception_period}" if perception_period != 1 else ""))


def main(argv: Sequence[str] | None = None) -> int:
    """The command line; a user error (a bad value, a missing or corrupt file) is one line on stderr, exit 2."""
    from lfp_lightning.cli import run_command

    args = list(sys.argv[1:] if argv is None else argv)
    return run_command("closed_loop", _main, args, prog="python -m sweeps.closed_loop")


def _main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    base = get_profile(args.profile)
    try:
        profile = with_budget(base, args.max_epochs)
        routes = RouteSource(args.suite, args.net, args.routes)
        runner = RunnerConfig(seed=args.seed, vehicles_per_lane_km=args.traffic, max_steps=args.max_steps)
        if args.workers < 1:
            raise ValueError(f"--workers: expected at least 1, got {args.workers}")
        if args.perception_period < 1:
            raise ValueError(f"--perception-period: expected at least 1, got {args.perception_period}")
    except ValueError as err:
        print(f"sweeps.closed_loop: {err}", file=sys.stderr)
        return 2
    with hold_folder(args.out, "python -m sweeps.closed_loop"):  # one sweep per output folder
        data_dir = ensure_dataset(args.data, base)
        rows = []
        for variant in args.variants:
            record = run_one(
                variant, args.seed, profile, data_dir, args.out, not args.no_wandb, args.force, save_checkpoint=True
            )
            print(f"closed_loop: {variant} seed {args.seed} trained ({record['seconds']} s)", flush=True)
            checkpoint = run_dir_of(args.out, profile, variant, args.seed) / "model.ckpt"
            rows.append(AgentSpec(variant, "lfp", checkpoint=str(checkpoint), perception_period=args.perception_period))
        rows += [AgentSpec(kind, kind) for kind in args.references]
        setup = EvaluationSetup(
            routes,
            runner,
            rig=str(data_dir),
            record_dir=args.record,
        )
        every = args.perception_period
        out = table_dir(args.out, profile.name, args.suite, args.seed, every)
        title = (
            f"Closed loop (profile {profile.name}, data {data_dir}), suite {args.suite}"
            f"{'' if args.routes is None else f' (first {args.routes} routes)'}, seed {args.seed}"
            f"{'' if every == 1 else f', variants perceive every {every} steps'}"
        )
        report = run_and_report(setup, rows, out, args.workers, title, load_rig(str(data_dir)), resume=args.resume)
        print(report["text"])
        print(f"closed_loop: wrote {out}/table.md, summary.json and one results file per row")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
