"""SUMO upkeep during a closed-loop run: CARLA-like light timings and removing deadlocked background vehicles."""

from __future__ import annotations

from typing import Any

from lfp_lightning.simtown.traffic import EGO_ID

__all__ = ["remove_stuck", "remove_vehicle", "retime_lights"]


def retime_lights(api: Any, green_s: float, yellow_s: float) -> None:
    """Set every signal programme's green phases to ``green_s`` and yellow phases to ``yellow_s`` seconds."""
    for tls in api.trafficlight.getIDList():
        logics = api.trafficlight.getAllProgramLogics(tls)
        if not logics:
            continue
        logic = logics[0]
        phases = []
        for phase in logic.phases:
            state = phase.state
            duration = yellow_s if "y" in state.lower() else green_s if "g" in state.lower() else phase.duration
            phases.append(api.trafficlight.Phase(duration, state, duration, duration))
        api.trafficlight.setProgramLogic(tls, api.trafficlight.Logic(logic.programID, logic.type, 0, phases))


def remove_vehicle(api: Any, vid: str) -> None:
    """Remove SUMO vehicle ``vid`` (dropping its subscription first)."""
    if vid in api.vehicle.getAllSubscriptionResults():
        api.vehicle.unsubscribe(vid)
    api.vehicle.remove(vid)


def remove_stuck(api: Any, limit_s: float) -> None:
    """Remove background vehicles waiting ``limit_s`` seconds or more, not at a red or yellow light (never the ego):
    those caught in SUMO lane-change or junction deadlocks."""
    for vid in api.vehicle.getIDList():
        if vid == EGO_ID or api.vehicle.getWaitingTime(vid) < limit_s:
            continue
        lights = api.vehicle.getNextTLS(vid)
        if lights and lights[0][3] in "rRyY":
            continue
        remove_vehicle(api, vid)
