"""The ego vehicle's geometry (SimTown's ego: a mid-size car) and the ego-frame BEV box, in metres.

The ego frame (``data/rig.py``: x forward, y left, z up) has its origin under
the centre of the ego's footprint, as SimTown's labels and the usual CARLA
agent frame have it. The rear axle, the reference point of the bicycle models
and of pure pursuit, lies ``REAR_AXLE_X_M`` along x from that origin. The
planner, the agents, the bicycle models, the closed-loop vehicle model and
SimTown's traffic read these values from here. ``BEV_MIN``/``BEV_MAX`` bound
the region the network perceives and the dataset labels (lane points, pillars);
the model (``model.priors``), the data format and the plots read them from here.
This module imports nothing, so data-only processes stay free of torch.
"""

from __future__ import annotations

__all__ = ["BEV_MAX", "BEV_MIN", "EGO_SIZE", "REAR_AXLE_X_M", "WHEELBASE_M"]

WHEELBASE_M = 2.9  # rear axle to front axle
REAR_AXLE_X_M = -1.45  # the rear axle's x in the ego frame: the footprint centre is 1.45 m ahead of it
EGO_SIZE = (4.6, 1.9, 1.5)  # length, width, height of the ego's box
BEV_MIN = (-20.0, -30.0, -4.0)  # x, y, z of the BEV box's low corner in the ego frame
BEV_MAX = (60.0, 30.0, 4.0)  # its high corner
