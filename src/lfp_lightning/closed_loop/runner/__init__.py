"""Driving agents through SimTown routes: ``runner`` (``ClosedLoopRunner``: one route, agent ↔ sensors ↔ SUMO),
``ego_motion`` (how the ego moves), ``world_checks`` (what is checked in the world each step for the scorer),
``world_view`` (privileged world access for experts), ``sumo_upkeep`` (light timings, deadlocks), ``expert``
(reference agents), ``evaluation`` (rows × routes, in process or in workers) and ``report`` (running a table's
rows and writing what ``lfp evaluate`` reports)."""
