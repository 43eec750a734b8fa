"""``WorldView``: privileged read access for expert agents (``attach_world``) to the route, actors and lights."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from lfp_lightning.closed_loop.routes.route_types import Route
from lfp_lightning.simtown.scene import ActorBox

__all__ = ["WorldView"]


@dataclass
class WorldView:
    """Privileged read access for expert agents (``attach_world``): route, actors and light states."""

    route: Route
    api: Any
    offset: tuple[float, float]  # agent world (right-handed CARLA world) = SUMO frame − offset
    actors: list[ActorBox] = field(default_factory=list)
    actor_ids: list[str] = field(default_factory=list)  # SUMO ids, aligned with ``actors``
    lane_kinds: dict[str, str] = field(default_factory=dict)  # lane id -> towns.LaneShape.kind
    ego_arc_m: float = 0.0

    def pedestrian_on_road(self, actor_id: str) -> bool:
        """Whether SUMO walker ``actor_id`` is on a crossing or a car lane, or moving (not standing on a sidewalk
        or walking area, which SUMO lets overlap the kerb corners of car lanes)."""
        kind = self.lane_kinds.get(str(self.api.person.getLaneID(actor_id)), "")
        return kind in ("crossing", "vehicle") or float(self.api.person.getSpeed(actor_id)) > 0.1

    def light_ahead(self, horizon_m: float) -> tuple[str, float]:
        """(SUMO state char, distance m) of the next route stop line within ``horizon_m``; ``("", inf)`` if none."""
        for stop in self.route.stop_lines:
            distance = stop.arc_m - self.ego_arc_m
            if 0.0 <= distance <= horizon_m:
                state = self.api.trafficlight.getRedYellowGreenState(stop.tls_id)
                return (state[stop.link_index] if stop.link_index < len(state) else "o"), distance
        return "", math.inf
