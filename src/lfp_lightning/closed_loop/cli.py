"""``lfp evaluate``: closed-loop evaluation in SimTown with leaderboard-1.0 scoring, one table row per agent.

Examples::

    lfp evaluate --ckpt runs/lfp.ckpt --suite short --out results/short
    lfp evaluate --ckpt A=a.ckpt --ckpt B=b.ckpt --ckpt C=c.ckpt --ckpt D=d.ckpt \\
        --agent sumo --agent expert --suite short --workers 2 --out results/short
    lfp evaluate --agent expert --suite long --routes 3 --record videos/ --out results/expert_long
    lfp evaluate --ckpt lfp.ckpt --suite xml:routes_town05_long.xml --net Town05.net.xml --out results/t5
    lfp evaluate --untrained D --suite short --routes 1 --max-steps 40 --out results/smoke   # speed only

Rows: each ``--ckpt [NAME=]PATH`` (an ``LFPModule`` checkpoint), each
``--prior [NAME=]PATH.npz`` (``lfp baseline --save``'s constant prior, driven
like a network), each ``--untrained VARIANT`` (an untrained tiny model: speed checks only) and each
reference ``--agent``: ``expert`` (privileged route follower driving the
vehicle model), ``sumo`` (SUMO's own driver moves the ego) or ``brake``.
``--suite long|short`` generates the suite on the held-out town
(``towns.EVAL_TOWN``); ``xml:PATH`` loads a leaderboard route file on the SUMO
network given by ``--net``, a ``.net.xml`` or an OpenDRIVE ``.xodr`` map
(converted with netconvert and cached, as ``lfp generate --towns`` does;
lights guessed with ``netconvert --tls.guess`` when the network has none).
``--out DIR`` receives ``<row>.json`` per row
(shaped like the leaderboard's checkpoint, rewritten atomically after every
route), ``table.md``, ``summary.json`` and ``setup.json`` (``--resume`` keeps the
routes already scored there by the same setup and rows); ``--record DIR`` one MP4 per row and
route (front camera beside a bird's-eye view with the planned path).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from lfp_lightning.variants import VARIANTS

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="lfp evaluate", description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--ckpt", "--checkpoint", dest="checkpoints", action="append", default=[], metavar="[NAME=]PATH",
        help="LFPModule checkpoint: one row each (repeatable)",
    )  # fmt: skip
    parser.add_argument(
        "--agent", dest="agents", action="append", default=[], choices=("lfp", "expert", "sumo", "brake"),
        help="reference row (repeatable); 'lfp' only says the --ckpt rows are wanted",
    )  # fmt: skip
    parser.add_argument(
        "--prior", dest="priors", action="append", default=[], metavar="[NAME=]PATH.npz",
        help="constant per-slot prior (lfp baseline --save) driven like a network: one row each (repeatable)",
    )  # fmt: skip
    parser.add_argument(
        "--untrained",
        action="append",
        default=[],
        choices=VARIANTS,
        metavar="VARIANT",
        help="untrained tiny VARIANT, a registered variant (speed checks)",
    )
    parser.add_argument("--suite", required=True, help="long | short | xml:ROUTES.xml (or ROUTES.xml)")
    parser.add_argument(
        "--net", help="network of an xml: suite: SUMO .net.xml (e.g. CARLA's Town05.net.xml) or OpenDRIVE .xodr"
    )
    parser.add_argument("--routes", type=int, help="evaluate only the first N routes")
    parser.add_argument("--out", required=True, help="results folder: <row>.json, table.md, summary.json")
    parser.add_argument("--workers", type=int, default=1, help="routes driven in parallel (one process each)")
    parser.add_argument("--record", metavar="DIR", help="write DIR/<row>/<route>.mp4 (front camera + BEV)")
    parser.add_argument("--resume", action="store_true", help="keep the routes already scored in --out")
    parser.add_argument(
        "--rig",
        help="sensor rig: a dataset folder (its dataset.json), a rig JSON file or a checkpoint storing one; "
        "default: the rig stored in the first --ckpt, else SimTown's default",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--weather", default="ClearNoon")
    parser.add_argument("--max-steps", type=int, help="stop each route after this many 20 Hz steps")
    parser.add_argument("--traffic", type=float, default=10.0, help="background vehicles per lane-km")
    parser.add_argument("--device", default="cpu")
    parser.add_argument(
        "--perception-period", type=int, default=1, metavar="N",
        help="LFP rows run their network (and read cameras and LiDAR) every N 20 Hz steps and follow the last "
        "plan in between (default 1: every step)",
    )  # fmt: skip
    parser.add_argument(
        "--occupancy-threshold", type=float, default=0.5, metavar="P",
        help="--ckpt rows stop for a path station whose occupancy probability exceeds P (default 0.5: logit > 0; "
        "scripts/occupancy_threshold.py picks P on validation frames)",
    )  # fmt: skip
    return parser


def _rows(args: argparse.Namespace) -> list[Any]:
    from lfp_lightning.closed_loop.runner.evaluation import AgentSpec
    from lfp_lightning.training.baseline import ConstantPrior

    period = args.perception_period
    threshold = args.occupancy_threshold
    if not 0.0 < threshold < 1.0:
        raise ValueError(f"--occupancy-threshold: a probability in (0, 1), got {threshold}")
    rows = [
        AgentSpec.from_checkpoint(text, args.device, period, occupancy_threshold=threshold) for text in args.checkpoints
    ]
    priors = [AgentSpec.from_checkpoint(text, args.device, period, kind="prior") for text in args.priors]
    for prior in priors:  # validated here, before any route is driven: a bad file is one line naming it
        ConstantPrior.load(str(prior.checkpoint))
    rows += priors
    rows += [
        AgentSpec(f"untrained-{v}", "lfp", variant=v, device=args.device, seed=args.seed, perception_period=period)
        for v in args.untrained
    ]
    if "lfp" in args.agents and not rows:
        raise ValueError("--agent lfp needs --ckpt CKPT (or --untrained VARIANT)")
    rows += [AgentSpec(kind, kind) for kind in dict.fromkeys(args.agents) if kind != "lfp"]
    if not rows:
        raise ValueError(
            "no agent to evaluate: give --ckpt CKPT, --prior PRIOR.npz, --untrained VARIANT or "
            "--agent expert|sumo|brake"
        )
    return rows


def _checkpoint_rig_source(rows: list[Any]) -> str | None:
    """The first checkpoint row's file when it stores a sensor rig (``lfp export --rig``), else None."""
    from lfp_lightning.cli.export import checkpoint_rig

    for row in rows:
        path = row.checkpoint if row.kind == "lfp" else None
        if path and Path(path).is_file() and checkpoint_rig(path) is not None:
            return str(path)
    return None


def _check_paths(args: argparse.Namespace) -> None:
    """``ValueError`` for a ``--device`` torch does not know or an ``--out``/``--record`` folder that cannot be made,
    before any route is driven."""
    import torch

    try:
        torch.device(args.device)
    except RuntimeError as err:  # torch's message lists some twenty device types
        raise ValueError(f"--device: expected cpu or cuda[:i], got {args.device!r}") from err
    for option, folder in (("--out", args.out), ("--record", args.record)):
        if folder is None:
            continue
        if not str(folder).strip():
            raise ValueError(f"{option}: give a folder; an empty path would write into the current folder")
        existing = Path(folder)
        while not existing.exists() and existing.parent != existing:
            existing = existing.parent
        if existing != Path(folder) and not existing.is_dir():
            raise ValueError(f"{option}: {folder} cannot be created: {existing} is a file, not a folder")


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from lfp_lightning.closed_loop.runner.evaluation import EvaluationSetup, RouteSource, load_rig, route_ids
    from lfp_lightning.closed_loop.runner.report import run_and_report
    from lfp_lightning.closed_loop.runner.runner import RunnerConfig

    try:
        _check_paths(args)
        rows = _rows(args)
        if args.rig is None:
            args.rig = _checkpoint_rig_source(rows)
        setup = EvaluationSetup(
            RouteSource(args.suite, args.net, args.routes),
            RunnerConfig(
                seed=args.seed, weather=args.weather, max_steps=args.max_steps, vehicles_per_lane_km=args.traffic
            ),
            rig=args.rig,
            record_dir=args.record,
        )
        if args.workers < 1:
            raise ValueError(f"--workers: expected at least 1, got {args.workers}")
        if not 0 <= args.seed < 2**32:  # numpy's and SUMO's seed range
            raise ValueError(f"--seed: expected an integer in [0, 2**32), got {args.seed}")
        ids = route_ids(setup)
        rig = load_rig(args.rig)
        for row in rows:
            row.check_rig(rig)
    except ValueError as err:
        print(f"lfp evaluate: {err}", file=sys.stderr)
        return 2
    out = Path(args.out)
    if out.suffix == ".json" or out.is_file():
        print(
            f"lfp evaluate: --out must be a results folder (<row>.json, table.md, summary.json), got the file {out}",
            file=sys.stderr,
        )
        return 2
    title = f"Closed loop, suite {args.suite} ({len(ids)} routes), seed {args.seed}, {args.weather}"
    try:
        report = run_and_report(setup, rows, out, args.workers, title, rig, resume=args.resume)
    except ValueError as err:  # a --resume folder of another setup, a corrupt results file
        print(f"lfp evaluate: {err}", file=sys.stderr)
        return 2
    print(report["text"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
