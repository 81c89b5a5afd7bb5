"""Global planner: A* on a hallway's occupancy grid (people ignored), the per-layout episode table, and the
paths on the device (``PathGeometry``: what the task, the baselines and the evaluation steer and score on).

The table holds, for every layout, ``episodes_per_layout`` start poses, goals ``goal_distance_m`` ahead
along a route, and the A* path between them resampled to ``path_spacing_m``. It is built once at start-up
so that resets never plan on the host: a reset only picks a row of the table on the device.

Measured 2026-12-13 on a 2-core CPU (the dev container, shared with other jobs): building the table for
16 layouts x 32 episodes (``generate_set(16, seed=0)``, robot radius 0.3 m, 0.1 m grid) takes 1.12 s of
CPU time (``time.process_time``, 7 runs, 1.11-1.15 s); wall time 0.95-1.2 s on a quiet machine and
2.8-3.3 s while both cores were busy with other jobs (load ~3). About half of it is the A* search and
a quarter line-of-sight smoothing. ``EpisodeTable.build_time_s`` records the wall time of each build.
"""

from __future__ import annotations

import heapq
import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np
import torch
import warp as wp

from scenes_usd.layout import HallwayLayout, point_at_arclength, polyline_length_m

log = logging.getLogger(__name__)

_SQRT2 = math.sqrt(2.0)
# (d_row, d_col, cost in cells)
_MOVES = ((0, 1, 1.0), (0, -1, 1.0), (1, 0, 1.0), (-1, 0, 1.0),
          (1, 1, _SQRT2), (1, -1, _SQRT2), (-1, 1, _SQRT2), (-1, -1, _SQRT2))


class NoPathError(ValueError):
    """No collision-free path between two points of a layout."""


def radius_cells(radius_m: float, resolution_m: float) -> int:
    """Inflation radius in cells for a robot of ``radius_m`` on a grid of ``resolution_m``."""
    return int(math.ceil(radius_m / resolution_m - 1e-9))


def inflate(occupancy: np.ndarray, radius_cells: int) -> np.ndarray:
    """``(H, W)`` bool: cells whose centre is within ``radius_cells`` cell widths of a blocked cell's centre.

    A disc-shaped dilation by shifted ORs (the grids are small; scipy is not a dependency).
    Cells outside the grid count as free here; hallway grids have a blocked border anyway.
    """
    occ = np.asarray(occupancy).astype(bool)
    if radius_cells <= 0:
        return occ.copy()
    h, w = occ.shape
    r = int(radius_cells)
    pad = np.pad(occ, r)
    out = np.zeros_like(occ)
    for dr in range(-r, r + 1):
        for dc in range(-r, r + 1):
            if dr * dr + dc * dc <= r * r:
                out |= pad[r + dr:r + dr + h, r + dc:r + dc + w]
    return out


def astar(blocked: np.ndarray, start_rc, goal_rc) -> list[tuple[int, int]] | None:
    """Shortest 8-connected path of cells from ``start_rc`` to ``goal_rc`` (both included), or None.

    Moves cost 1 (straight) or sqrt(2) (diagonal); a diagonal move needs both cells beside it free (no
    corner cutting). Octile-distance heuristic, so the result is optimal. Returns None when no path exists
    or when the start or goal cell is blocked; raises ``ValueError`` for cells outside the grid.

    Hand-written with ``heapq``: our dependency set has no well-kept, dependency-free grid A*, and the
    grids (~100 x 100 cells) are small enough for plain Python.
    """
    blocked = np.asarray(blocked, dtype=bool)
    if blocked.ndim != 2:
        raise ValueError(f"blocked must be a 2-D grid, got shape {blocked.shape}")
    h, w = blocked.shape
    (sr, sc), (gr, gc) = (tuple(int(v) for v in start_rc), tuple(int(v) for v in goal_rc))
    for name, (r, c) in (("start", (sr, sc)), ("goal", (gr, gc))):
        if not (0 <= r < h and 0 <= c < w):
            raise ValueError(f"{name} cell (row={r}, col={c}) is outside the {h} x {w} grid")
    if blocked[sr, sc] or blocked[gr, gc]:
        return None
    flat = blocked.ravel().tolist()
    start, goal = sr * w + sc, gr * w + gc

    def heuristic(r, c):
        dy, dx = abs(r - gr), abs(c - gc)
        return dx + dy + (_SQRT2 - 2.0) * min(dx, dy)

    g = {start: 0.0}
    parent = {start: -1}
    closed = bytearray(h * w)
    heap = [(heuristic(sr, sc), heuristic(sr, sc), start)]     # (f, h, cell): ties go to the deeper node
    while heap:
        _f, _h, idx = heapq.heappop(heap)
        if closed[idx]:
            continue
        gcost = g[idx]
        if idx == goal:
            path = []
            while idx != -1:
                path.append(divmod(idx, w))
                idx = parent[idx]
            return path[::-1]
        closed[idx] = 1
        r, c = divmod(idx, w)
        for dr, dc, cost in _MOVES:
            nr, nc = r + dr, c + dc
            if nr < 0 or nr >= h or nc < 0 or nc >= w:
                continue
            n = nr * w + nc
            if flat[n] or closed[n]:
                continue
            if dr and dc and (flat[r * w + nc] or flat[nr * w + c]):
                continue
            ng = gcost + cost
            if ng < g.get(n, math.inf):
                g[n] = ng
                parent[n] = idx
                hn = heuristic(nr, nc)
                heapq.heappush(heap, (ng + hn, hn, n))
    return None


def segments_clear(blocked: np.ndarray, p0_xy_cells, p1_xy_cells) -> np.ndarray:
    """``(K,)`` bool: whether each straight segment between points in grid units (x = col, y = row,
    continuous; cell (r, c) spans [c, c+1) x [r, r+1)) touches only free cells of ``blocked``.

    Conservative: samples every <= 0.25 cell and checks the four corners of a box of half the sample step
    around each sample, so every point of the segment lies in a checked cell. Outside the grid is blocked.
    """
    p0 = np.atleast_2d(np.asarray(p0_xy_cells, np.float64))
    p1 = np.atleast_2d(np.asarray(p1_xy_cells, np.float64))
    p0 = np.broadcast_to(p0, p1.shape) if len(p0) == 1 else p0
    d = p1 - p0
    n = np.maximum(2, np.ceil(np.linalg.norm(d, axis=1) / 0.25).astype(np.int64) + 1)
    seg = np.repeat(np.arange(len(d)), n)
    first = np.cumsum(n) - n
    t = (np.arange(len(seg)) - first[seg]) / (n[seg] - 1)
    pts = p0[seg] + t[:, None] * d[seg]
    half = (0.5 * np.abs(d) / (n - 1)[:, None] + 1e-9)[seg]
    h, w = blocked.shape
    bad = np.zeros(len(seg), dtype=bool)
    for sign in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
        cells = np.floor(pts + half * np.array(sign)).astype(np.int64)
        inside = (cells[:, 0] >= 0) & (cells[:, 0] < w) & (cells[:, 1] >= 0) & (cells[:, 1] < h)
        bad |= ~inside
        bad[inside] |= blocked[cells[inside, 1], cells[inside, 0]]
    return np.bincount(seg, weights=bad, minlength=len(d)) == 0


def segment_is_clear(blocked: np.ndarray, p0_xy_cells, p1_xy_cells) -> bool:
    """One segment of :func:`segments_clear`."""
    return bool(segments_clear(blocked, p0_xy_cells, p1_xy_cells)[0])


def _shortcut(blocked: np.ndarray, pts: np.ndarray, chunk: int = 12) -> np.ndarray:
    """Greedy line-of-sight smoothing of a polyline in grid units: from each kept point jump to the last
    point before the first one that is out of sight (checked ``chunk`` points at a time, after a first
    try of the final point). The raw segments are valid by construction, so the walk always advances."""
    out, i, last = [pts[0]], 0, len(pts) - 1
    while i < last:
        if segments_clear(blocked, pts[i], pts[last])[0]:
            out.append(pts[last])
            break
        j = i + 1                                        # pts[i] -> pts[j] is known to be usable
        while j < last:
            cand = np.arange(j + 1, min(j + chunk, last) + 1)
            clear = segments_clear(blocked, pts[i], pts[cand])
            if clear.all():
                j = int(cand[-1])
                continue
            j = int(cand[np.argmin(clear)]) - 1
            break
        out.append(pts[j])
        i = j
    return np.asarray(out)


def resample_polyline(points_xy: np.ndarray, spacing_m: float, blocked: np.ndarray | None = None,
                      origin_xy=None, resolution_m: float | None = None) -> np.ndarray:
    """Points every ``spacing_m`` of arc length along a polyline, first and last point included.

    With ``blocked`` (and the grid's origin/resolution) a polyline corner is kept as an extra point
    wherever the chord between two resampled points would cut the corner across a blocked cell, so the
    resampled polyline stays on free cells whenever the input does.
    """
    p = np.asarray(points_xy, dtype=np.float64)
    keep = np.concatenate([[True], np.linalg.norm(np.diff(p, axis=0), axis=1) > 1e-9])
    p = p[keep]
    if len(p) == 1:
        return p.copy()
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    total = cum[-1]
    s = np.arange(int(math.floor(total / spacing_m + 1e-9)) + 1) * spacing_m
    if total - s[-1] > 1e-6:
        s = np.append(s, total)
    s[-1] = total
    out = np.stack([np.interp(s, cum, p[:, 0]), np.interp(s, cum, p[:, 1])], axis=1)
    if blocked is None:
        return out
    ok = segments_clear(blocked, (out[:-1] - origin_xy) / resolution_m, (out[1:] - origin_xy) / resolution_m)
    result = [out[0]]
    for k in range(1, len(out)):
        if not ok[k - 1]:                                                  # keep the corners in between
            result.extend(p[(cum > s[k - 1] + 1e-9) & (cum < s[k] - 1e-9)])
        result.append(out[k])
    return np.asarray(result)


def plan_path(layout: HallwayLayout, start_xy, goal_xy, robot_radius_m: float = 0.3, spacing_m: float = 0.25,
              smooth: bool = True, blocked: np.ndarray | None = None) -> np.ndarray:
    """Collision-free path ``(P, 2)`` float32 world xy from ``start_xy`` to ``goal_xy`` (both included).

    A* on the occupancy grid inflated by ``robot_radius_m`` (or on ``blocked`` if given), then optional
    line-of-sight smoothing, then resampling every ``spacing_m``. Every point and every segment of the
    result lies on free cells of the inflated grid. Raises :class:`NoPathError` when no path exists and
    ``ValueError`` for points outside the grid.
    """
    res = layout.resolution_m
    if blocked is None:
        blocked = inflate(layout.occupancy, radius_cells(robot_radius_m, res))
    start_xy, goal_xy = np.asarray(start_xy, np.float64), np.asarray(goal_xy, np.float64)
    cells = astar(blocked, layout.world_to_cell(start_xy), layout.world_to_cell(goal_xy))
    if cells is None:
        raise NoPathError(f"layout {layout.name!r}: no collision-free path for a robot of radius "
                          f"{robot_radius_m} m from {start_xy.tolist()} to {goal_xy.tolist()}")
    origin = np.asarray(layout.grid_origin_xy, np.float64)
    centres = np.asarray(cells, dtype=np.float64)[:, ::-1] + 0.5               # (x, y) in grid units
    pts = np.concatenate([[(start_xy - origin) / res], centres, [(goal_xy - origin) / res]])
    if smooth:
        pts = _shortcut(blocked, pts)
    world = origin + pts * res
    return resample_polyline(world, spacing_m, blocked, origin, res).astype(np.float32)


# --------------------------------------------------------------------------------------------- episodes
@dataclass
class EpisodeTable:
    """Cached episodes for L layouts x E episodes (float32/int32, C-contiguous, ready for ``wp.array``).

    start_xy (L, E, 2) [m], start_yaw (L, E) [rad] (route tangent), goal_xy (L, E, 2) [m],
    path_xy (L, E, Pmax, 2) [m] padded by repeating the last point, path_len (L, E) number of valid
    points, path_length_m (L, E), route_index (L, E) which route of the layout, start_arclength_m (L, E)
    where the start lies along that route (the goal is ``goal_distance_m`` further).
    """

    start_xy: np.ndarray
    start_yaw: np.ndarray
    goal_xy: np.ndarray
    path_xy: np.ndarray
    path_len: np.ndarray
    path_length_m: np.ndarray
    route_index: np.ndarray
    start_arclength_m: np.ndarray
    layout_names: list[str] = field(default_factory=list)
    goal_distance_m: float = 5.0
    robot_radius_m: float = 0.3
    path_spacing_m: float = 0.25
    build_time_s: float = 0.0

    @property
    def num_layouts(self) -> int:
        return self.start_xy.shape[0]

    @property
    def episodes_per_layout(self) -> int:
        return self.start_xy.shape[1]

    @property
    def max_path_points(self) -> int:
        return self.path_xy.shape[2]

    def arrays(self) -> dict[str, np.ndarray]:
        """The numeric fields by name, C-contiguous float32 / int32 (upload each with ``wp.array``)."""
        names = ("start_xy", "start_yaw", "goal_xy", "path_xy", "path_len", "path_length_m", "route_index",
                 "start_arclength_m")
        return {n: np.ascontiguousarray(getattr(self, n)) for n in names}


def _edge_blocked_centres(occupancy: np.ndarray, origin_xy, res: float) -> np.ndarray:
    """World xy of blocked cells next to a free cell (the nearest blocked cell of a free point is one)."""
    occ = occupancy.astype(bool)
    free = np.pad(~occ, 1)
    h, w = occ.shape
    near_free = np.zeros_like(occ)
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            near_free |= free[1 + dr:1 + dr + h, 1 + dc:1 + dc + w]
    rc = np.argwhere(occ & near_free)
    return np.asarray(origin_xy) + (rc[:, ::-1] + 0.5) * res


def clearance_m(xy, edge_centres_xy: np.ndarray, res: float) -> float:
    """Distance [m] from a point to the nearest blocked cell (as a square of side ``res``)."""
    d = np.maximum(np.abs(edge_centres_xy - np.asarray(xy)) - res / 2, 0.0)
    return float(np.sqrt((d ** 2).sum(axis=1)).min()) if len(d) else math.inf


def build_episode_table(layouts: list[HallwayLayout], episodes_per_layout: int = 32, goal_distance_m: float = 5.0,
                        robot_radius_m: float = 0.3, seed: int = 0, path_spacing_m: float = 0.25,
                        max_path_points: int = 64, lateral_jitter_m: float = 0.25,
                        start_clearance_m: float | None = None) -> EpisodeTable:
    """Draw starts along each layout's routes, put goals ``goal_distance_m`` further along the route (arc
    length), and plan the A* path between them on the grid inflated by ``robot_radius_m``.

    Starts: a random route (of those at least ``goal_distance_m`` long), a uniform arc position, a lateral
    offset up to ``lateral_jitter_m`` off the centreline, kept ``start_clearance_m`` (default robot radius
    + 0.2 m) from walls and obstacles. Layout ``l`` uses ``numpy.random.default_rng([seed, l])``.
    Raises ``ValueError`` when a layout has no long-enough route or a path needs more than
    ``max_path_points`` points.
    """
    if not layouts:
        raise ValueError("build_episode_table needs at least one layout")
    if episodes_per_layout < 1:
        raise ValueError(f"episodes_per_layout must be >= 1, got {episodes_per_layout}")
    t0 = time.perf_counter()
    clear_m = robot_radius_m + 0.2 if start_clearance_m is None else start_clearance_m
    n_l, n_e, n_p = len(layouts), int(episodes_per_layout), int(max_path_points)
    start = np.zeros((n_l, n_e, 2), np.float32)
    yaw = np.zeros((n_l, n_e), np.float32)
    goal = np.zeros((n_l, n_e, 2), np.float32)
    paths = np.zeros((n_l, n_e, n_p, 2), np.float32)
    plen = np.zeros((n_l, n_e), np.int32)
    plen_m = np.zeros((n_l, n_e), np.float32)
    route_idx = np.zeros((n_l, n_e), np.int32)
    arc0 = np.zeros((n_l, n_e), np.float32)
    for li, layout in enumerate(layouts):
        rng = np.random.default_rng([int(seed), li])
        res = layout.resolution_m
        blocked = inflate(layout.occupancy, radius_cells(robot_radius_m, res))
        edges = _edge_blocked_centres(layout.occupancy, layout.grid_origin_xy, res)
        lengths = layout.route_lengths_m()
        usable = [i for i, length in enumerate(lengths) if length >= goal_distance_m + 1e-6]
        if not usable:
            raise ValueError(f"layout {layout.name!r}: no route is at least goal_distance_m={goal_distance_m} m "
                             f"long (route lengths {[round(v, 2) for v in lengths]} m)")
        for e in range(n_e):
            ri = usable[int(rng.integers(len(usable)))]
            route = layout.routes[ri].astype(np.float64)
            s = float(rng.uniform(0.0, lengths[ri] - goal_distance_m))
            p, tangent = point_at_arclength(route, s)
            normal = np.array([-tangent[1], tangent[0]])
            for attempt in range(21):
                off = float(rng.uniform(-lateral_jitter_m, lateral_jitter_m)) if attempt < 20 else 0.0
                xy = p + normal * off
                if clearance_m(xy, edges, res) >= clear_m:
                    break
            else:
                raise ValueError(f"layout {layout.name!r}: route {ri} at arc {s:.2f} m has less than "
                                 f"{clear_m} m clearance even on the centreline")
            g, _ = point_at_arclength(route, s + goal_distance_m)
            path = plan_path(layout, xy, g, robot_radius_m, path_spacing_m, blocked=blocked)
            if len(path) > n_p:
                raise ValueError(f"layout {layout.name!r}: path of {len(path)} points exceeds max_path_points="
                                 f"{n_p}; raise max_path_points or path_spacing_m")
            start[li, e], goal[li, e], yaw[li, e] = xy, g, math.atan2(tangent[1], tangent[0])
            paths[li, e, :len(path)] = path
            paths[li, e, len(path):] = path[-1]
            plen[li, e], plen_m[li, e] = len(path), polyline_length_m(path)
            route_idx[li, e], arc0[li, e] = ri, s
    dt = time.perf_counter() - t0
    log.info("episode table: %d layouts x %d episodes built in %.2f s", n_l, n_e, dt)
    return EpisodeTable(start, yaw, goal, paths, plen, plen_m, route_idx, arc0,
                        layout_names=[l.name for l in layouts], goal_distance_m=float(goal_distance_m),
                        robot_radius_m=float(robot_radius_m), path_spacing_m=float(path_spacing_m),
                        build_time_s=dt)


def path_right_normals(path_xy: np.ndarray, path_len: np.ndarray) -> np.ndarray:
    """(..., Pm, 2) unit normals pointing right of each path's direction at its points: central differences of
    the points (one-sided at the ends), the last segment's over the padding; zeros for a one-point path.
    ``path_xy`` (..., Pm, 2), ``path_len`` (...) the valid points of each path (the episode table's arrays)."""
    p = np.asarray(path_xy, np.float64)
    last = np.maximum(np.asarray(path_len).astype(np.int64)[..., None] - 1, 0)   # (..., 1)
    k = np.arange(p.shape[-2])
    i0 = np.where(k >= last, np.maximum(last - 1, 0), np.maximum(k - 1, 0))  # the end and the padding: the last segment
    i1 = np.where(k >= last, last, k + 1)
    t = np.take_along_axis(p, i1[..., None], -2) - np.take_along_axis(p, i0[..., None], -2)
    norm = np.linalg.norm(t, axis=-1, keepdims=True)
    t = np.where(norm > 1e-9, t / np.maximum(norm, 1e-9), 0.0)
    return np.stack([t[..., 1], -t[..., 0]], -1).astype(np.float32)


class PathGeometry:
    """The episodes' paths as device tensors, with projection and arc-length lookup (torch, batched): the one
    place the task, the baselines and the evaluation read the path the robot is given.

    ``rows()`` gives each world's current row ``layout * E + episode`` of the episode table (read live from
    ``env.world``), so the geometry follows auto-resets. With ``task.lane_offset_m`` > 0 every world's path is the
    A* path moved that far to the side its crowd keeps to (``world_lane_side``: right in right-hand traffic), point
    by point along the path's right normal: the robot is asked to keep to the lane walking its way (the social norm
    of passing on the right; Chen, Everett, Liu & How 2017, "Socially aware motion planning with deep reinforcement
    learning", IROS). Arc lengths stay the A* path's (at a bend the moved path is a little shorter or longer).
    """

    def __init__(self, env):
        ep = env.episodes
        L, E, Pm, _ = ep.path_xy.shape
        dev = env.device
        self.num_episodes = E
        self.paths = torch.as_tensor(ep.path_xy.reshape(L * E, Pm, 2), dtype=torch.float32, device=dev)
        self.path_len = torch.as_tensor(ep.path_len.reshape(-1), dtype=torch.long, device=dev)
        seg = torch.linalg.norm(self.paths[:, 1:] - self.paths[:, :-1], dim=-1)
        self.cum = torch.cat([torch.zeros(L * E, 1, device=dev), torch.cumsum(seg, dim=1)], dim=1).contiguous()
        self.lane_offset_m = float(env.cfg.task.lane_offset_m)
        self.right_normals = torch.as_tensor(path_right_normals(ep.path_xy, ep.path_len).reshape(L * E, Pm, 2),
                                             dtype=torch.float32, device=dev)
        self._lane_side = wp.to_torch(env.world.world_lane_side)
        self._layout = wp.to_torch(env.world.world_layout)
        self._episode = wp.to_torch(env.world.world_episode)

    def rows(self) -> torch.Tensor:
        return self._layout.long() * self.num_episodes + self._episode.long()

    def world_paths(self, rows: torch.Tensor) -> torch.Tensor:
        """(N, Pm, 2) each world's path [m]: the A* path of its row, moved to its crowd's side by the lane offset."""
        p = self.paths[rows]
        if self.lane_offset_m == 0.0:
            return p
        return p + self.right_normals[rows] * (self.lane_offset_m * self._lane_side)[:, None, None]

    def total_length(self, rows: torch.Tensor) -> torch.Tensor:
        return self.cum[rows, -1]

    def goal(self, rows: torch.Tensor) -> torch.Tensor:
        return self.world_paths(rows)[:, -1]

    @staticmethod
    def _nearest_segment(p: torch.Tensor, xy: torch.Tensor):
        """For paths ``p`` (N, Pm, 2) and points ``xy`` (N, 2): the nearest segment's index (N,), the fraction
        along it (N,), its squared length (N,), its vector (N, 2), the nearest point (N, 2) and the distance (N,).
        The padding repeats a path's last point: its zero-length segments give that point."""
        a, b = p[:, :-1], p[:, 1:]
        d = b - a
        L2 = (d * d).sum(-1)
        t = (((xy[:, None, :] - a) * d).sum(-1) / L2.clamp(min=1e-12)).clamp(0.0, 1.0)
        t = torch.where(L2 > 1e-12, t, torch.zeros_like(t))
        q = a + d * t[..., None]
        dist = torch.linalg.norm(q - xy[:, None, :], dim=-1)
        dmin, i = dist.min(dim=1)
        pick = lambda x: x.gather(1, i.view(-1, *([1] * (x.dim() - 1))).expand(-1, 1, *x.shape[2:]))[:, 0]  # noqa: E731
        return i, pick(t), pick(L2), pick(d), pick(q), dmin

    def project(self, xy: torch.Tensor, rows: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Arc length [m] of the nearest point of each world's path to ``xy`` (N, 2), and the distance [m]."""
        i, t, L2, _, _, dmin = self._nearest_segment(self.world_paths(rows), xy)
        s = self.cum[rows].gather(1, i[:, None])[:, 0] + t * torch.sqrt(L2)
        return s, dmin

    def astar_offset_m(self, xy: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
        """(N,) signed distance [m] of each ``xy`` (N, 2) from its row's A* path (not the lane-moved one), left of
        the path's direction positive: ``evaluation.path_offset_m`` on the device, for the training log."""
        _, _, _, d, q, dmin = self._nearest_segment(self.paths[rows], xy)
        r = xy - q
        side = torch.sign(d[:, 0] * r[:, 1] - d[:, 1] * r[:, 0])
        return side * dmin

    def point_at(self, rows: torch.Tensor, arcs: torch.Tensor) -> torch.Tensor:
        """Points (N, K, 2) at arc lengths ``arcs`` (N, K) [m] along each world's path (clamped to its ends)."""
        cum = self.cum[rows]
        p = self.world_paths(rows)
        arcs = torch.minimum(arcs.clamp(min=0.0), cum[:, -1:])
        Pm = cum.shape[1]
        i = (torch.searchsorted(cum, arcs.contiguous(), right=True) - 1).clamp(0, Pm - 2)
        c0, c1 = cum.gather(1, i), cum.gather(1, i + 1)
        t = ((arcs - c0) / (c1 - c0).clamp(min=1e-9)).clamp(0.0, 1.0)
        a = p.gather(1, i[..., None].expand(-1, -1, 2))
        b = p.gather(1, (i + 1)[..., None].expand(-1, -1, 2))
        return a + (b - a) * t[..., None]
