"""``lfp evaluate``: closed-loop evaluation in SimTown with leaderboard-1.0 scoring.

Examples::

    lfp evaluate --checkpoint runs/lfp.ckpt --suite short --out results_short.json
    lfp evaluate --agent expert --suite long --routes 3 --out expert_long.json
    lfp evaluate --checkpoint lfp.ckpt --suite xml:routes_town05_long.xml --net Town05.net.xml --out t5.json
    lfp evaluate --untrained D --suite short --routes 1 --max-steps 40 --out smoke.json   # speed check only

``--suite long|short`` generates the suite on the held-out town
(``towns.EVAL_TOWN``); ``xml:PATH`` loads a leaderboard route file on the
SUMO network given by ``--net`` (lights guessed with ``netconvert
--tls.guess`` when the network has none). The results file is written
atomically after every route, shaped like the leaderboard's checkpoint.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from tqdm import tqdm

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="lfp evaluate", description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", "--ckpt", dest="checkpoint", help="LFPModule checkpoint (agent 'lfp')")
    parser.add_argument("--agent", choices=("lfp", "expert", "brake"), default="lfp")
    parser.add_argument("--untrained", metavar="VARIANT", help="untrained tiny model of VARIANT (speed checks)")
    parser.add_argument("--suite", required=True, help="long | short | xml:ROUTES.xml (or ROUTES.xml)")
    parser.add_argument("--net", help="SUMO network for an xml: suite (e.g. CARLA's Town05.net.xml)")
    parser.add_argument("--routes", type=int, help="evaluate only the first N routes")
    parser.add_argument("--out", required=True, help="results JSON (leaderboard format)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--weather", default="ClearNoon")
    parser.add_argument("--max-steps", type=int, help="stop each route after this many 20 Hz steps")
    parser.add_argument("--traffic", type=float, default=10.0, help="background vehicles per lane-km")
    parser.add_argument("--device", default="cpu")
    return parser


def _routes(args: argparse.Namespace) -> tuple[Any, list[Any]]:
    from lfp_lightning.closed_loop.routes import generate_suite, load_route_xml
    from lfp_lightning.simtown.towns import EVAL_TOWN, load_network_town, load_town

    if args.suite in ("long", "short"):
        town = load_town(EVAL_TOWN)
        routes = generate_suite(town, args.suite)
    elif args.suite.startswith("xml:") or args.suite.endswith(".xml"):
        if not args.net:
            raise ValueError("--suite xml:PATH needs --net NETWORK.net.xml")
        town = load_network_town(args.net)
        if not town.net.getTrafficLights():
            town = load_network_town(args.net, guess_traffic_lights=True)
        routes = load_route_xml(args.suite.removeprefix("xml:"), town)
    else:
        raise ValueError(f"--suite: expected long, short or xml:PATH, got {args.suite!r}")
    if args.routes is not None:
        routes = routes[: args.routes]
    return town, routes


def _agent_factory(args: argparse.Namespace) -> Callable[[], Any]:
    """A fresh agent per route (as the leaderboard does); the network is loaded once."""
    if args.agent == "expert":
        from lfp_lightning.closed_loop.expert import RouteExpertAgent

        return RouteExpertAgent
    if args.agent == "brake":
        from lfp_lightning.closed_loop.expert import AlwaysBrakeAgent

        return AlwaysBrakeAgent
    from lfp_lightning.agents.lfp_agent import LFPAgent, load_net

    if args.untrained:
        import torch

        from lfp_lightning.variants import build

        torch.manual_seed(args.seed)
        net: Any = build(args.untrained, "tiny")
    elif args.checkpoint:
        net = load_net(args.checkpoint, map_location=args.device)
    else:
        raise ValueError("--agent lfp needs --checkpoint CKPT (or --untrained VARIANT)")
    return lambda: LFPAgent(net=net, device=args.device)


def _progress(bar: Any) -> Callable[[int, Any], None]:
    def update(_step: int, _scorer: Any) -> None:
        bar.update(1)

    return update


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from lfp_lightning.closed_loop.results import results_document, summary, write_results
    from lfp_lightning.closed_loop.runner import ClosedLoopRunner, RunnerConfig

    try:
        town, routes = _routes(args)
        make_agent = _agent_factory(args)
    except ValueError as err:
        print(f"lfp evaluate: {err}", file=sys.stderr)
        return 2
    config = RunnerConfig(
        seed=args.seed, weather=args.weather, max_steps=args.max_steps, vehicles_per_lane_km=args.traffic
    )
    runner = ClosedLoopRunner(town, config=config)
    scores = []
    started = time.perf_counter()
    sensors = [str(s.get("id")) for s in make_agent().sensors()]
    try:
        for index, route in enumerate(routes):
            with tqdm(desc=route.route_id, unit="step", leave=False) as bar:
                score = runner.run_route(route, make_agent(), index, on_step=_progress(bar))
            if args.untrained:
                score.meta["untrained_variant"] = args.untrained
            scores.append(score)
            write_results(Path(args.out), results_document(scores, len(routes), sensors))
            print(
                f"{route.route_id}: {score.status.value}  DS {score.driving_score:.1f}  RC {score.route_completion:.1f}"
                f"  IS {score.penalty:.3f}  ({score.meta['steps']} steps, {score.meta['steps_per_second']:.1f} steps/s)"
            )
    finally:
        runner.close()
    means = summary(scores)
    print(
        f"{args.suite}: DS {means['DS']:.2f}  RC {means['RC']:.2f}  IS {means['IS']:.3f}  over {len(scores)} routes; "
        f"{runner.steps_run / max(runner.wall_s, 1e-9):.1f} closed-loop steps/s, "
        f"{time.perf_counter() - started:.1f} s wall in all -> {args.out}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
