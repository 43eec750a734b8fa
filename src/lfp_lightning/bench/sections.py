"""Per-module wall-clock breakdown of an ``LFPNet`` forward, instrumented from outside the model.

``SectionTimer`` wraps, for the duration of a ``with`` block, the calls that
make up the paper's modules and accumulates their *exclusive* time (a
section's time excludes the sections it calls), so the sections add up to
the whole forward:

==================  ===========================================================
section             what is timed
==================  ===========================================================
backbone            ``image_branch.backbone`` (ResNet trunk)
clm                 rest of ``image_branch``: 1x1 projection, position encoding,
                    coarse lane prior, transformer image block (Sec. III-B)
pillarisation       ``pillarize`` (Sec. III-C)
sampling            ``sample_lane_pillars`` (lane-level sampling, ``V_lane``)
lfe_encoder         rest of ``lidar_branch.encode``: pillar encoder, q_lidar and
                    memory projections, diagnostics
lfe_lidar_block     ``lidar_branch.refine`` (transformer LiDAR block)
cqf                 ``fusion`` weights, query integration, feature enhancement
heads               ``heads``
other               what ``LFPNet.forward`` does itself
==================  ===========================================================

Nothing in the model is edited: modules get their ``forward`` shadowed by an
instance attribute, bound methods likewise, and the two functions
``lidar_branch`` imports are swapped in that module's namespace; all of it
is restored on exit. The device is synchronised at every boundary, which
adds a little time on a GPU: use these numbers for shares, the plain
latency benchmark for totals.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import torch

from lfp_lightning.bench.timing import synchronize
from lfp_lightning.model import lidar_branch as lidar_branch_module
from lfp_lightning.model.net import LFPNet

__all__ = ["SECTIONS", "SectionTimer"]

SECTIONS = (
    "backbone",
    "clm",
    "pillarisation",
    "sampling",
    "lfe_encoder",
    "lfe_lidar_block",
    "cqf",
    "heads",
    "other",
)


class SectionTimer:
    """Context manager accumulating exclusive seconds per section of ``net``'s forward (see module docstring)."""

    def __init__(self, net: LFPNet, device: torch.device) -> None:
        self.net = net
        self.device = device
        self.seconds: dict[str, float] = dict.fromkeys(SECTIONS, 0.0)
        self._stack: list[list[Any]] = []  # [section, resumed_at]
        self._restore: list[Callable[[], None]] = []

    def _enter(self, section: str) -> None:
        synchronize(self.device)
        now = time.perf_counter()
        if self._stack:
            parent = self._stack[-1]
            self.seconds[parent[0]] += now - parent[1]
        self._stack.append([section, now])

    def _exit(self) -> None:
        synchronize(self.device)
        now = time.perf_counter()
        section, resumed = self._stack.pop()
        self.seconds[section] += now - resumed
        if self._stack:
            self._stack[-1][1] = now

    def _timed(self, section: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            self._enter(section)
            try:
                return fn(*args, **kwargs)
            finally:
                self._exit()

        return wrapper

    def _shadow(self, obj: Any, name: str, section: str) -> None:
        """Shadow ``obj.name`` with a timed version (instance attribute), removed on exit."""
        had_own = name in vars(obj)
        original = getattr(obj, name)
        object.__setattr__(obj, name, self._timed(section, original))

        def restore() -> None:
            if had_own:
                object.__setattr__(obj, name, original)
            else:
                object.__delattr__(obj, name)

        self._restore.append(restore)

    def _swap_function(self, name: str, section: str) -> None:
        original = getattr(lidar_branch_module, name)
        setattr(lidar_branch_module, name, self._timed(section, original))
        self._restore.append(lambda: setattr(lidar_branch_module, name, original))

    def __enter__(self) -> SectionTimer:
        net = self.net
        self._shadow(net, "forward", "other")
        self._shadow(net.image_branch, "forward", "clm")
        self._shadow(net.image_branch.backbone, "forward", "backbone")
        for method in ("weights", "integrate_queries", "enhance_features"):
            self._shadow(net.fusion, method, "cqf")
        self._shadow(net.heads, "forward", "heads")
        if net.lidar_branch is not None:
            self._shadow(net.lidar_branch, "encode", "lfe_encoder")
            self._shadow(net.lidar_branch, "refine", "lfe_lidar_block")
            self._swap_function("pillarize", "pillarisation")
            self._swap_function("sample_lane_pillars", "sampling")
        return self

    def __exit__(self, *exc: object) -> None:
        while self._restore:
            self._restore.pop()()
        self._stack.clear()

    def reset(self) -> None:
        self.seconds = dict.fromkeys(SECTIONS, 0.0)
