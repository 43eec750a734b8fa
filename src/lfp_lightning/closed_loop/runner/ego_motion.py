"""How the ego moves in a closed-loop run: by the agent's controls, or by SUMO's own driver.

The runner (``runner.ClosedLoopRunner``) is given one ``EgoMotion``:

* ``KinematicMotion`` (the default): the agent's steer / throttle / brake drive
  the ``VehicleModel`` (kinematic bicycle with actuator limits); the result is
  written into SUMO with ``vehicle.moveToXY(..., keepRoute=2)`` so that the
  background traffic sees and reacts to the ego. SUMO's own speed and
  lane-change checks are switched off for the ego (speed mode 0, lane-change
  mode 0): SUMO never overrides the agent.
* ``SumoDriverMotion``: SUMO's driver models move the ego along the route's
  edges — the Krauss car-following model (``sigma = 0``, so deterministic),
  SUMO's junction and right-of-way logic, its traffic-light obedience and its
  strategic lane changes. The agent's controls are ignored. This is the
  "SUMO expert" reference row of ``lfp evaluate``: the same driver that produced
  the SimTown training data, scored by the same rules as a learned agent. Its
  route beyond the route end is extended by ``TrafficSimulation`` so that it
  never arrives (leaves the simulation) before the scorer has seen the route
  completed.

Both return the ego as a ``VehicleState`` (rear-axle pose in the SUMO frame,
metres / radians / m/s) after each 20 Hz step.
"""

from __future__ import annotations

import math
from typing import Any, Protocol

from lfp_lightning.core.ego import EGO_SIZE
from lfp_lightning.planning.vehicle import VehicleControl, VehicleModel, VehicleState
from lfp_lightning.simtown.traffic import EGO_ID, TrafficSimulation

__all__ = ["EgoMotion", "KinematicMotion", "SumoDriverMotion", "place_ego"]

_SUMO_DEFAULT_SPEED_MODE = 31  # all of SUMO's safety checks (speed limit, gaps, deceleration, lights)
_SUMO_DEFAULT_LANE_CHANGE_MODE = 1621  # strategic, cooperative, speed gain, keep right; respect others


class EgoMotion(Protocol):
    """Moves the ego one simulation step (see module docstring)."""

    def configure(self, sim: TrafficSimulation, state: VehicleState) -> None:
        """Called once, right after SUMO inserted the ego at ``state``."""

    def before_step(self, sim: TrafficSimulation, state: VehicleState, command: VehicleControl) -> VehicleState:
        """Apply the agent's ``command`` before SUMO steps; returns the ego state SUMO is given."""

    def after_step(self, sim: TrafficSimulation, state: VehicleState) -> VehicleState:
        """The ego state after SUMO stepped (``state`` is what ``before_step`` returned)."""


def place_ego(api: Any, vehicle: VehicleModel, state: VehicleState, keep_route: int = 2) -> None:
    """Put the ego's front bumper (SUMO's reference point) where ``state`` says with ``moveToXY``: mapped onto the
    nearest lane (``keep_route=2``) or onto the nearest edge of its route (``1``). This also forces the insertion of
    a vehicle SUMO has not inserted yet."""
    cx, cy = vehicle.centre(state)
    half = EGO_SIZE[0] / 2.0
    fx, fy = cx + half * math.cos(state.yaw), cy + half * math.sin(state.yaw)
    api.vehicle.moveToXY(EGO_ID, "", -1, fx, fy, 90.0 - math.degrees(state.yaw), keep_route)


class KinematicMotion:
    """The agent drives: ``VehicleModel.step`` then ``moveToXY`` into SUMO."""

    def __init__(self, vehicle: VehicleModel) -> None:
        self.vehicle = vehicle

    def configure(self, sim: TrafficSimulation, state: VehicleState) -> None:
        api = sim.raw()
        api.vehicle.setSpeedMode(EGO_ID, 0)
        api.vehicle.setLaneChangeMode(EGO_ID, 0)
        place_ego(api, self.vehicle, state)
        api.vehicle.setSpeed(EGO_ID, max(state.speed, 0.0))

    def before_step(self, sim: TrafficSimulation, state: VehicleState, command: VehicleControl) -> VehicleState:
        new_state = self.vehicle.step(state, command)
        api = sim.raw()
        place_ego(api, self.vehicle, new_state)
        api.vehicle.setSpeed(EGO_ID, max(new_state.speed, 0.0))
        return new_state

    def after_step(self, sim: TrafficSimulation, state: VehicleState) -> VehicleState:
        return state


class SumoDriverMotion:
    """SUMO's driver moves the ego; the agent's controls are ignored."""

    def __init__(self, vehicle: VehicleModel) -> None:
        self.vehicle = vehicle

    def configure(self, sim: TrafficSimulation, state: VehicleState) -> None:
        api = sim.raw()
        api.vehicle.setSpeedMode(EGO_ID, _SUMO_DEFAULT_SPEED_MODE)
        api.vehicle.setLaneChangeMode(EGO_ID, _SUMO_DEFAULT_LANE_CHANGE_MODE)
        # SUMO delays an insertion whose safe gaps are not free; the route start is where the ego must be
        place_ego(api, self.vehicle, state, keep_route=1)

    def before_step(self, sim: TrafficSimulation, state: VehicleState, command: VehicleControl) -> VehicleState:
        return state

    def after_step(self, sim: TrafficSimulation, state: VehicleState) -> VehicleState:
        if not sim.ego_present():  # teleported away or arrived: the ego stands where it was last seen
            return VehicleState(state.x, state.y, state.yaw, 0.0)
        ego = sim.ego_state()
        return self.vehicle.from_centre(ego.x, ego.y, ego.yaw, ego.speed)
