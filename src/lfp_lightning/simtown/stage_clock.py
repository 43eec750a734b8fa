"""CPU seconds spent in each stage of SimTown generation (``RouteRunner.clock``).

``with clock("cameras"): ...`` adds the process CPU time (``time.process_time``:
this process only, not SUMO's if it ran in another one; libsumo runs inside
it) of the block to the stage's total. ``lfp bench --only simtown`` reports
the totals per frame.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

__all__ = ["STAGES", "StageClock"]

STAGES = ("world", "sumo", "snapshot", "labels", "cameras", "lidar", "write")
"""``world``: building a town's mesh, renderer and ray-casting scene (once a town a process); ``sumo``: SUMO
start, warm-up and stepping; ``snapshot``: the ego state, actors, lights and signal read from SUMO; ``labels``:
double-edge and driving labels; ``cameras`` / ``lidar``: rendering and ray casting; ``write``: checks, JPEG,
npz and files."""


@dataclass
class StageClock:
    """Accumulated CPU seconds per stage (``STAGES``) and frames written."""

    seconds: dict[str, float] = field(default_factory=lambda: dict.fromkeys(STAGES, 0.0))
    frames: int = 0

    @contextmanager
    def __call__(self, stage: str) -> Iterator[None]:
        if stage not in self.seconds:
            raise KeyError(f"StageClock: unknown stage {stage!r}; stages: {', '.join(STAGES)}")
        start = time.process_time()
        try:
            yield
        finally:
            self.seconds[stage] += time.process_time() - start
