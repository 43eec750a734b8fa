"""SUMO actor poses read two ways: subscribed after every step (the closed loop) or polled when asked (generation)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from lfp_lightning.simtown.towns import load_town
from lfp_lightning.simtown.traffic import EGO_ID, PolledPoses, SubscribedPoses, TrafficConfig, TrafficSimulation


def test_polled_poses_are_the_subscribed_ones_until_traci_removes_a_vehicle(tmp_path: Path) -> None:
    town = load_town("town_grid", tmp_path / "nets")
    config = TrafficConfig(warmup_s=5.0, vehicles_per_lane_km=14.0, pedestrians_per_km=12.0)
    subscribed, polled = SubscribedPoses(), PolledPoses()
    with TrafficSimulation(town, 3, tmp_path / "sumo", config, duration_s=60.0, poses=subscribed) as sim:
        api = sim.raw()
        sim.advance(config.warmup_s)
        sim.add_ego()
        for _ in range(4):
            sim.advance(0.5)
            for domain in (api.vehicle, api.person):
                assert subscribed.read(domain) == polled.read(domain)  # ids, positions and angles, bit for bit
            assert sim.actors() and any(i == EGO_ID for i, _, _ in polled.read(api.vehicle))
        ids, _ = sim.actors_with_ids()
        removed = next(i for i in ids if i.startswith("v"))
        api.vehicle.unsubscribe(removed)  # libsumo refuses a subscribed vehicle that is gone
        api.vehicle.remove(removed)
        # in the step of the removal the subscribed results still hold it; SUMO's road does not
        assert removed in {i for i, _, _ in subscribed.read(api.vehicle)}
        assert removed not in {i for i, _, _ in polled.read(api.vehicle)}
        sim.advance(0.1)
        assert subscribed.read(api.vehicle) == polled.read(api.vehicle)
        assert removed not in {i for i, _, _ in polled.read(api.vehicle)}


@pytest.mark.parametrize("reader", [SubscribedPoses, PolledPoses])
def test_snapshots_keep_the_same_actors_with_either_reader(tmp_path: Path, reader: type) -> None:
    town = load_town("town_grid", tmp_path / "nets")
    config = TrafficConfig(warmup_s=5.0)
    with TrafficSimulation(town, 4, tmp_path / "sumo", config, duration_s=30.0, poses=reader()) as sim:
        sim.advance(config.warmup_s)
        sim.add_ego()
        sim.advance(0.5)
        ids, boxes = sim.actors_with_ids(around=(0.0, 0.0))
        api = sim.raw()
        expected = sorted(i for i in api.vehicle.getIDList() if i != EGO_ID)
        expected += sorted(api.person.getIDList())
        within = [i for i in expected if _planar_distance(api, i) <= config.actor_radius_m]
        assert ids == within and len(boxes) == len(ids) and ids


def _planar_distance(api: Any, actor_id: str) -> float:
    domain = api.vehicle if actor_id in api.vehicle.getIDList() else api.person
    x, y, _ = domain.getPosition3D(actor_id)
    return float((x * x + y * y) ** 0.5)
