"""Driving agents with the CARLA leaderboard interface (``LFPAgent``) and their CARLA-format I/O."""

from lfp_lightning.agents.carla_io import GeoReference, carla_sensor_specs
from lfp_lightning.agents.lfp_agent import LFPAgent, get_entry_point, sensor_batch_from_carla
from lfp_lightning.agents.route_planner import RoutePlanner, downsample_route

__all__ = [
    "GeoReference",
    "LFPAgent",
    "RoutePlanner",
    "carla_sensor_specs",
    "downsample_route",
    "get_entry_point",
    "sensor_batch_from_carla",
]
