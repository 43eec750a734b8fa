"""SimTown: the embedded driving world that writes LFP datasets (docs/simtown.md).

World half: ``towns`` (SUMO ``netgenerate`` presets or any ``.net.xml``),
``terrain`` (rolling hills), ``world_mesh`` (static triangle mesh),
``traffic`` (SUMO vehicles, pedestrians and the expert ego), ``labels``
(double-edge and driving labels), ``generate`` (the ``lfp generate``
pipeline). Sensors: ``camera`` (Panda3D), ``lidar`` (embree), ``weather``.
Submodules are imported on use; this package imports nothing heavy.
"""

from lfp_lightning.simtown.scene import ActorBox, LightHead, SceneSnapshot, StaticMesh, SurfaceClass

__all__ = ["ActorBox", "LightHead", "SceneSnapshot", "StaticMesh", "SurfaceClass"]
