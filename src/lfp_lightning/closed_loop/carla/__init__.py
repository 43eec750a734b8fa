"""The CARLA side of the closed loop: ``carla_frame`` (CARLA world ↔ SUMO network coordinates) and
``carla_sensors`` (SimTown sensors in the formats a leaderboard agent reads)."""
