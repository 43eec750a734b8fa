"""Where the routes of a closed-loop results file that ended standing (blocked, timed out) stopped.

    python scripts/lab/where_stopped.py results/cpu/closed_loop_p4/long_seed0/lfp_cpu.json [...] [--town town_eval]

For each such route: the distance (m) from the ego's final position to the nearest traffic-light head's stop
line (the end of a signal-controlled lane, ``world_mesh.traffic_light_mounts``, any approach), in the x/y plane.
SimTown hangs each head over its stop line, so a small distance means the car stands where its front camera
cannot see the light.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from lfp_lightning.closed_loop.scoring.score_types import RouteStatus
from lfp_lightning.simtown.towns import load_town
from lfp_lightning.simtown.world_mesh import traffic_light_mounts

STANDING = (RouteStatus.BLOCKED.value, RouteStatus.TIMED_OUT.value)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("results", nargs="+", type=Path, help="lfp evaluate results files (<row>.json)")
    parser.add_argument("--town", default="town_eval", help="the SimTown town the routes ran in")
    parser.add_argument("--near", type=float, default=12.0, help="count stops closer than this (m)")
    args = parser.parse_args()
    stop_lines = np.array([mount.position[:2] for mount in traffic_light_mounts(load_town(args.town))])
    for path in args.results:
        try:
            records = json.loads(path.read_text())["_checkpoint"]["records"]
        except (OSError, ValueError, KeyError, TypeError) as err:
            parser.error(f"{path}: not an lfp evaluate results file with _checkpoint.records ({err!r})")
        distances = sorted(
            float(np.hypot(*(stop_lines - np.asarray(r["meta"]["final_position"])).T).min())
            for r in records
            if r["status"] in STANDING
        )
        near = sum(d < args.near for d in distances)
        shown = ", ".join(f"{d:.1f}" for d in distances)
        print(f"{path}: {near} of {len(distances)} standing ends within {args.near:g} m of a stop line ({shown} m)")


if __name__ == "__main__":
    main()
