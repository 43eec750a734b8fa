"""Lane-level pillar sampling (paper Sec. III-C, ``V_lane``).

For every ROI point of ``R_lane`` keep the nearest non-empty pillar, so a
sample always yields exactly ``N_d * N_p`` kept pillars (600 in the paper
configuration; two ROI points may keep the same pillar). A pillar is the box
``lower..upper`` (its grid cell in x/y, its points' own z extent), and the
distance from an ROI point to a pillar is the Euclidean distance to that box
(0 inside it). Ties go to the pillar with the lowest cell number.

With the grid, the search is an exact branch and bound over a pyramid of
cell blocks (``LEVELS``: 16 x 16, 4 x 4 and single cells). A block's box is
its cells' x/y extent and its pillars' joint z extent (empty: no box), so
the distance to a block's box never exceeds the distance to any of its
pillars. Each ROI point first descends greedily (nearest block, nearest
sub-block, nearest cell) to a pillar whose distance bounds the answer; then
only the blocks whose box is not farther than that bound are opened, level
by level. The cost follows the ROI points and the blocks near them, not the
number of pillars. Every distance is computed with the brute force's own
float operations (cell edges as ``pillarize`` computes them), so the result
equals the brute force bit for bit, ties included.
"""

from __future__ import annotations

import contextlib
import functools
import itertools
from dataclasses import dataclass

import torch
from torch import Tensor

from lfp_lightning.model.pillars import PillarGrid, Pillars

__all__ = ["LanePillars", "box_distance_sq", "sample_lane_pillars"]

LEVELS = (16, 4, 1)  # block sides (cells) of the search's levels, coarse to fine; each divides the previous


@dataclass
class LanePillars:
    """The pillars kept for ``Q = N_d * N_p`` ROI points.

    ``index [B, Q]`` slot into ``Pillars`` (-1 where the sample has no
    pillar), ``found [B, Q]`` bool, ``points [B, Q, T, 4]`` and
    ``point_mask [B, Q, T]`` their points, ``center [B, Q, 3]`` (m),
    ``distance [B, Q]`` ROI-point-to-pillar distance (m, inf when not found).
    """

    index: Tensor
    found: Tensor
    points: Tensor
    point_mask: Tensor
    center: Tensor
    distance: Tensor

    def unique_count(self) -> Tensor:
        """``[B]`` number of distinct pillars kept per sample."""
        keys = torch.where(self.found, self.index, torch.full_like(self.index, -1)).sort(dim=1).values
        first = torch.ones_like(keys, dtype=torch.bool)
        first[:, 1:] = keys[:, 1:] != keys[:, :-1]
        return (first & (keys >= 0)).sum(dim=1)


def box_distance_sq(query: Tensor, lower: Tensor, upper: Tensor) -> Tensor:
    """Squared distance ``[B, Q, M]`` from points ``[B, Q, 3]`` to boxes ``[B, M, 3]`` (0 inside).

    Computed one axis at a time on ``[B, Q, M]`` planes: a ``[B, Q, M, 3]``
    tensor reduced over its size-3 last axis is about twice as slow on a CPU.
    """
    total = torch.zeros((), dtype=query.dtype, device=query.device)
    for axis in range(3):
        q = query[:, :, axis, None]
        gap = torch.clamp(lower[:, None, :, axis] - q, min=0) + torch.clamp(q - upper[:, None, :, axis], min=0)
        total = total + gap * gap
    return total


def _gap(position: Tensor, lower: Tensor, upper: Tensor) -> Tensor:
    """Distance (m) from ``position`` to the interval ``lower..upper`` (broadcast; 0 inside).

    Equals the brute force's ``clamp(lower - p, 0) + clamp(p - upper, 0)`` bit for bit: with ``lower <= upper``
    at most one of the two is positive (an empty cell's ``inf..-inf`` gives inf).
    """
    return torch.maximum(lower - position, position - upper).clamp(min=0)


@dataclass
class _Edges:
    """Lower and upper edges (m) of every cell of the padded grid along x (``[NX]`` each) and y (``[NY]``).

    Computed as ``pillarize`` computes a pillar's (``low + index * size``, then ``+ size``), so a cell's
    distances equal the brute force's bit for bit; a block's edges are those of its end cells, so a block
    never lies inside any of its cells (the operations are monotone).
    """

    x_lower: Tensor
    x_upper: Tensor
    y_lower: Tensor
    y_upper: Tensor

    @classmethod
    def of(cls, grid: PillarGrid, nx: int, ny: int, dtype: torch.dtype, device: torch.device) -> _Edges:
        out = []
        for axis, count in ((0, nx), (1, ny)):
            lower = grid.bev_min[axis] + torch.arange(count, device=device).to(dtype) * grid.pillar_size[axis]
            out += [lower, lower + grid.pillar_size[axis]]
        return cls(*out)

    @staticmethod
    def _pick(lower: Tensor, upper: Tensor, block: Tensor, side: int) -> tuple[Tensor, Tensor]:
        flat = block.flatten()
        pick_lower = lower[::side].index_select(0, flat).view_as(block)
        return pick_lower, upper[side - 1 :: side].index_select(0, flat).view_as(block)

    def x(self, block: Tensor, side: int) -> tuple[Tensor, Tensor]:
        """Lower and upper x edges (m) of the blocks ``block`` (columns of ``side`` cells)."""
        return self._pick(self.x_lower, self.x_upper, block, side)

    def y(self, block: Tensor, side: int) -> tuple[Tensor, Tensor]:
        """Lower and upper y edges (m) of the blocks ``block`` (rows of ``side`` cells)."""
        return self._pick(self.y_lower, self.y_upper, block, side)


@dataclass
class _Level:
    """One level of the block pyramid: blocks of ``side x side`` cells.

    ``z_low`` / ``z_high`` ``[B, nx, ny]`` (blocks, x-major) the lowest ``z_min`` / highest ``z_max`` of a
    block's pillars (m; +inf / -inf for an empty block, whose distance is then inf).
    """

    side: int
    z_low: Tensor
    z_high: Tensor

    def distance_sq(self, coords: Tensor, batch: Tensor, jx: Tensor, jy: Tensor, edges: _Edges) -> Tensor:
        """``[A, C, P]`` squared distance (m^2) from points ``coords [3, P]`` (sample ``batch [P]``) to the blocks.

        The blocks are the columns ``jx [A, P]`` times the rows ``jy [C, P]`` (the points last: long inner
        loops). The sum runs in the brute force's order (x, y, z), so on single cells it equals it bit for bit.
        """
        gap_x = _gap(coords[0], *edges.x(jx, self.side))  # [A, P]
        gap_y = _gap(coords[1], *edges.y(jy, self.side))  # [C, P]
        b, nx, ny = self.z_low.shape
        column = jx * ny if b == 1 else jx * ny + batch * (nx * ny)
        flat = (column[:, None] + jy[None]).flatten()  # [A * C * P]
        shape = (jx.shape[0], jy.shape[0], coords.shape[1])
        z_low = self.z_low.view(-1).index_select(0, flat).view(shape)
        z_high = self.z_high.view(-1).index_select(0, flat).view(shape)
        gap_z = _gap(coords[2], z_low, z_high)
        return ((gap_x * gap_x)[:, None] + (gap_y * gap_y)[None]) + gap_z * gap_z


@functools.lru_cache(maxsize=16)
def _edges(grid: PillarGrid, nx: int, ny: int, dtype: torch.dtype, device: torch.device) -> _Edges:
    """``_Edges.of`` once per grid, padded size, dtype and device (they do not depend on the sweep)."""
    with torch.inference_mode(False), torch.no_grad():
        return _Edges.of(grid, nx, ny, dtype, device)


def _levels(pillars: Pillars, grid: PillarGrid) -> tuple[list[_Level], Tensor, _Edges]:
    """The pyramid of ``LEVELS`` (coarse to fine) over the grid padded to whole top blocks, and the slot map.

    The slot map ``[B, NX, NY]`` (padded cells) holds each non-empty cell's pillar slot, -1 elsewhere; the
    edges are the padded grid's.
    """
    b = pillars.valid.shape[0]
    nx, ny = -(-grid.nx // LEVELS[0]) * LEVELS[0], -(-grid.ny // LEVELS[0]) * LEVELS[0]
    device, dtype = pillars.valid.device, pillars.lower.dtype
    bi, mi = torch.nonzero(pillars.valid, as_tuple=True)
    cell = pillars.cell[bi, mi]
    where = (bi, cell // grid.ny, cell % grid.ny)
    slot = torch.full((b, nx, ny), -1, dtype=torch.long, device=device).index_put_(where, mi)
    z_low = torch.full((b, nx, ny), float("inf"), dtype=dtype, device=device).index_put_(where, pillars.z_min[bi, mi])
    z_high = torch.full((b, nx, ny), -float("inf"), dtype=dtype, device=device).index_put_(where, pillars.z_max[bi, mi])
    levels = [_Level(1, z_low, z_high)]
    for side in reversed(LEVELS[:-1]):
        f = side // levels[-1].side
        _, fx, fy = levels[-1].z_low.shape
        z_low = levels[-1].z_low.view(b, fx // f, f, fy // f, f).amin(dim=(2, 4))
        z_high = levels[-1].z_high.view(b, fx // f, f, fy // f, f).amax(dim=(2, 4))
        levels.append(_Level(side, z_low, z_high))
    if torch.compiler.is_compiling():  # traced into the graph (dynamo would skip the cache, with a warning)
        return levels[::-1], slot, _Edges.of(grid, nx, ny, dtype, device)
    return levels[::-1], slot, _edges(grid, nx, ny, dtype, device)


def _children(jx: Tensor, jy: Tensor, factor: int) -> tuple[Tensor, Tensor]:
    """Columns and rows ``[factor, P]`` of the sub-blocks, one level down, of the blocks ``jx, jy [P]``."""
    steps = torch.arange(factor, device=jx.device)[:, None]
    return jx * factor + steps, jy * factor + steps


def _greedy_bound(coords: Tensor, batch: Tensor, top: Tensor, levels: list[_Level], edges: _Edges) -> Tensor:
    """``[S]`` squared distance to one pillar per row: the nearest top block's nearest sub-block's ... nearest cell.

    ``top [nx, ny, S]`` are the rows' distances to the top blocks. A non-empty block has a non-empty sub-block,
    so the descent ends on a pillar; a row whose sample has no pillar gets -1 (no block passes that bound).
    """
    ny = top.shape[1]
    best, k = top.flatten(0, 1).min(dim=0)
    jx, jy = k // ny, k % ny
    for coarse, fine in itertools.pairwise(levels):
        f = coarse.side // fine.side
        cx, cy = _children(jx, jy, f)
        dist, k = fine.distance_sq(coords, batch, cx, cy, edges).flatten(0, 1).min(dim=0)
        jx, jy = jx * f + k // f, jy * f + k % f
    return torch.where(torch.isfinite(best), dist, -1.0)


def _lowest_per_row(rows: int, row: Tensor, dist: Tensor, cell: Tensor) -> tuple[Tensor, Tensor]:
    """Per row of ``rows``: the smallest of ``dist [P]`` over its entries ``row [P]``, ties to the lowest ``cell``.

    Returns ``[rows]`` squared distances (inf where a row has no entry) and cells (-1 there).
    """
    best = dist.new_full((rows,), float("inf")).scatter_reduce(0, row, dist, reduce="amin")
    big = torch.iinfo(torch.long).max
    keyed = torch.where(dist == best.index_select(0, row), cell, big)
    lowest = torch.full((rows,), big, dtype=torch.long, device=cell.device).scatter_reduce(0, row, keyed, reduce="amin")
    return best, torch.where(lowest == big, -1, lowest)


def _pyramid_search(
    point: Tensor, batch: Tensor, levels: list[_Level], slot: Tensor, edges: _Edges
) -> tuple[Tensor, Tensor]:
    """Exact nearest pillar of each of ``point [S, 3]`` (sample ``batch [S]``): slot ``[S]`` and squared distance.

    Every block whose distance does not exceed the greedy bound is opened, down to single cells; -1 / inf
    for a row whose sample has no pillar.
    """
    _, nx, ny = levels[0].z_low.shape
    s, device = point.shape[0], point.device
    coords = point.t().contiguous()  # [3, S]: each coordinate contiguous
    columns, rows = torch.arange(nx, device=device)[:, None], torch.arange(ny, device=device)[:, None]
    top = levels[0].distance_sq(coords, batch, columns.expand(nx, s), rows.expand(ny, s), edges)  # [nx, ny, S]
    bound = _greedy_bound(coords, batch, top, levels, edges)
    jx, jy, row = torch.nonzero(top <= bound, as_tuple=True)
    for coarse, fine in itertools.pairwise(levels):
        f = coarse.side // fine.side
        cx, cy = _children(jx, jy, f)
        dist = fine.distance_sq(coords.index_select(1, row), batch.index_select(0, row), cx, cy, edges)  # [f,f,P]
        if fine is levels[-1]:
            dist, k = dist.flatten(0, 1).min(dim=0)  # children x-major: the first minimum is the lowest cell number
            jx, jy = jx * f + k // f, jy * f + k % f
            break
        a, c, pair = torch.nonzero(dist <= bound.index_select(0, row), as_tuple=True)
        row, jx, jy = row.index_select(0, pair), jx.index_select(0, pair) * f + a, jy.index_select(0, pair) * f + c
    _, nx, ny = slot.shape
    cell = (batch.index_select(0, row) * nx + jx) * ny + jy
    best, cell = _lowest_per_row(s, row, dist, cell)
    return torch.where(cell >= 0, torch.take(slot, cell.clamp(min=0)), -1), best


@torch.no_grad()
def _nearest(roi: Tensor, pillars: Pillars, grid: PillarGrid | None = None) -> tuple[Tensor, Tensor]:
    """Slot ``[B, Q]`` and box distance ``[B, Q]`` (m, inf where none) of each ROI point's nearest pillar.

    With ``grid``: the pyramid search. Without: every pillar for every row.
    """
    b, q, _ = roi.shape
    if pillars.lower.shape[1] == 0:
        return torch.full((b, q), -1, dtype=torch.long, device=roi.device), roi.new_full((b, q), float("inf"))
    roi = roi.to(pillars.lower.dtype)
    if grid is None:
        dist = box_distance_sq(roi, pillars.lower, pillars.upper).masked_fill(~pillars.valid[:, None], float("inf"))
        best, index = dist.min(dim=-1)
        return index, best.sqrt()
    # inference mode: fewer dispatcher steps, the outputs cloned into ordinary tensors; torch.compile cannot
    # trace inference tensors, and its graph has no dispatcher steps to save
    with contextlib.nullcontext() if torch.compiler.is_compiling() else torch.inference_mode():
        levels, slot, edges = _levels(pillars, grid)
        batch = torch.arange(b, device=roi.device).repeat_interleave(q)
        index, best = _pyramid_search(roi.reshape(b * q, 3), batch, levels, slot, edges)
        distance = best.view(b, q).sqrt()
    return index.view(b, q).clone(), distance.clone()


def sample_lane_pillars(lane_prior: Tensor, pillars: Pillars, grid: PillarGrid | None = None) -> LanePillars:
    """Keep, for each ROI point of ``lane_prior [B, N_d, N_p, 3]`` (m), the nearest non-empty pillar.

    ``grid`` is the grid ``pillars`` were made on; with it the search skips
    most pillars (same result), without it every pillar is compared.
    """
    b = lane_prior.shape[0]
    roi = lane_prior.detach().reshape(b, -1, 3)
    index, distance = _nearest(roi, pillars, grid)
    found = torch.isfinite(distance)
    safe = torch.where(found, index, torch.zeros_like(index))
    if pillars.points.shape[1] == 0:
        t = pillars.points.shape[2]
        points = pillars.points.new_zeros((b, roi.shape[1], t, 4))
        mask = torch.zeros((b, roi.shape[1], t), dtype=torch.bool, device=roi.device)
        center = pillars.points.new_zeros((b, roi.shape[1], 3))
    else:
        m, t = pillars.points.shape[1:3]
        flat = (torch.arange(b, device=roi.device)[:, None] * m + safe).view(-1)  # into [B * M]
        points = pillars.points.reshape(b * m, t, 4).index_select(0, flat).view(b, -1, t, 4)
        mask = pillars.point_mask.reshape(b * m, t).index_select(0, flat).view(b, -1, t) & found[..., None]
        center = pillars.center.reshape(b * m, 3).index_select(0, flat).view(b, -1, 3)
    return LanePillars(
        index=torch.where(found, index, torch.full_like(index, -1)),
        found=found,
        points=points,
        point_mask=mask,
        center=center,
        distance=distance,
    )
