"""HallwayLayout: one procedurally generated hallway in plain numpy arrays (metres, world frame, z up).

A layout is what a USD stage (``scenes_usd.usd_io``) stores and what the simulation and the planner use:
the static boxes, the occupancy grid of the hallway without people, the robot routes along the
corridor centrelines and the axes of the crowd's two opposing streams. Every world is separate, so all
layouts are centred near the origin and may overlap in space.

Grid convention: cell ``(row, col)`` covers world ``x in [ox + col*res, ox + (col+1)*res)`` and
``y in [oy + row*res, oy + (row+1)*res)`` with ``(ox, oy) = grid_origin_xy``; row index = y, column = x.
A cell is blocked (1) when its centre is outside the hallway or inside a box.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

KINDS = ("straight", "l_bend", "t_junction", "crossing")
BOX_KINDS = ("wall", "pillar", "bench", "recess")


def polyline_length_m(points_xy: np.ndarray) -> float:
    """Total length of a polyline ``(N, 2)`` [m]."""
    p = np.asarray(points_xy, dtype=np.float64)
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0


def point_at_arclength(points_xy: np.ndarray, s_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Point and unit tangent of a polyline at arc length ``s_m`` (clamped to [0, length])."""
    p = np.asarray(points_xy, dtype=np.float64)
    seg = np.diff(p, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])
    s = float(np.clip(s_m, 0.0, cum[-1]))
    i = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1))
    while seg_len[i] <= 0.0 and i > 0:      # degenerate (zero-length) segment
        i -= 1
    t = (s - cum[i]) / seg_len[i] if seg_len[i] > 0 else 0.0
    return p[i] + t * seg[i], seg[i] / max(seg_len[i], 1e-12)


def project_to_polyline(points_xy: np.ndarray, xy: np.ndarray) -> float:
    """Arc length [m] of the point on the polyline nearest to ``xy``."""
    p = np.asarray(points_xy, dtype=np.float64)
    q = np.asarray(xy, dtype=np.float64)
    seg = np.diff(p, axis=0)
    seg_len2 = np.maximum((seg ** 2).sum(axis=1), 1e-24)
    t = np.clip(((q - p[:-1]) * seg).sum(axis=1) / seg_len2, 0.0, 1.0)
    d = np.linalg.norm(p[:-1] + t[:, None] * seg - q, axis=1)
    i = int(np.argmin(d))
    cum = np.concatenate([[0.0], np.cumsum(np.sqrt(seg_len2))])
    return float(cum[i] + t[i] * np.sqrt(seg_len2[i]))


def points_in_boxes(xy: np.ndarray, boxes: np.ndarray, margin_m: float = 0.0) -> np.ndarray:
    """``(N,)`` bool: which points lie inside any oriented box footprint (grown by ``margin_m``)."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    inside = np.zeros(len(xy), dtype=bool)
    for cx, cy, hx, hy, yaw, _h in np.asarray(boxes, dtype=np.float64).reshape(-1, 6):
        c, s = np.cos(yaw), np.sin(yaw)
        dx, dy = xy[:, 0] - cx, xy[:, 1] - cy
        lx, ly = c * dx + s * dy, -s * dx + c * dy        # point in the box frame
        inside |= (np.abs(lx) <= hx + margin_m) & (np.abs(ly) <= hy + margin_m)
    return inside


def distance_to_box_m(xy: np.ndarray, box: np.ndarray) -> np.ndarray:
    """``(N,)`` distance [m] from points to one oriented box footprint (0 inside)."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    cx, cy, hx, hy, yaw, _h = (float(v) for v in box)
    c, s = np.cos(yaw), np.sin(yaw)
    dx, dy = xy[:, 0] - cx, xy[:, 1] - cy
    lx, ly = c * dx + s * dy, -s * dx + c * dy
    ex, ey = np.maximum(np.abs(lx) - hx, 0.0), np.maximum(np.abs(ly) - hy, 0.0)
    return np.hypot(ex, ey)


@dataclass
class HallwayLayout:
    """One hallway: static boxes, occupancy grid, robot routes and crowd stream axes (all metres).

    boxes:            (B, 6) float32 rows ``[cx, cy, half_x, half_y, yaw_rad, height_m]``; each box stands on
                      the floor (z from 0 to height). ``box_kinds[i]`` in ``BOX_KINDS``.
    occupancy:        (H, W) uint8, 1 = blocked, 0 = free, of the hallway without people.
    grid_origin_xy:   (2,) float64 world xy of the corner of cell (0, 0); ``resolution_m`` cell size.
    routes:           robot routes, each an (R, 2) float32 polyline along corridor centrelines;
                      ``route`` is ``routes[0]``.
    stream_axes:      (S, 2, 2) float32; ``stream_axes[s] = (start_xy, end_xy)`` of a corridor centreline
                      segment that the crowd walks along in both directions.
    corridor_widths_m: (K,) float32 clear width of each corridor.
    free_area_m2:     area of the free cells.
    """

    name: str
    kind: str
    boxes: np.ndarray
    box_kinds: list[str]
    occupancy: np.ndarray
    grid_origin_xy: np.ndarray
    routes: list[np.ndarray]
    stream_axes: np.ndarray
    corridor_widths_m: np.ndarray
    free_area_m2: float
    resolution_m: float = 0.1
    seed: int = -1                      # generator seed (-1: unknown / hand-made)

    @property
    def route(self) -> np.ndarray:
        """The primary route, ``routes[0]``, (R, 2) float32."""
        return self.routes[0]

    @property
    def grid_shape(self) -> tuple[int, int]:
        return tuple(self.occupancy.shape)

    def world_to_cell(self, xy: np.ndarray) -> np.ndarray:
        """Integer ``(..., 2)`` (row, col) of the cells holding world points ``(..., 2)`` (may be outside)."""
        xy = np.asarray(xy, dtype=np.float64)
        cr = np.floor((xy - self.grid_origin_xy) / self.resolution_m).astype(np.int64)
        return cr[..., ::-1]

    def cell_to_world(self, rc: np.ndarray) -> np.ndarray:
        """World xy ``(..., 2)`` of the centres of cells ``(..., 2)`` (row, col)."""
        rc = np.asarray(rc, dtype=np.float64)
        return self.grid_origin_xy + (rc[..., ::-1] + 0.5) * self.resolution_m

    def is_free_xy(self, xy: np.ndarray) -> np.ndarray:
        """``(N,)`` bool: points on free cells (points outside the grid are blocked)."""
        rc = self.world_to_cell(np.asarray(xy).reshape(-1, 2))
        h, w = self.occupancy.shape
        ok = (rc[:, 0] >= 0) & (rc[:, 0] < h) & (rc[:, 1] >= 0) & (rc[:, 1] < w)
        out = np.zeros(len(rc), dtype=bool)
        out[ok] = self.occupancy[rc[ok, 0], rc[ok, 1]] == 0
        return out

    def route_lengths_m(self) -> list[float]:
        return [polyline_length_m(r) for r in self.routes]

    def validate(self) -> None:
        """Check shapes, dtypes and consistency; raise ``ValueError`` naming the problem."""
        def bad(msg):
            raise ValueError(f"layout {self.name!r}: {msg}")

        if self.kind not in KINDS:
            bad(f"kind {self.kind!r} is unknown; allowed {KINDS}")
        b = self.boxes
        if not isinstance(b, np.ndarray) or b.ndim != 2 or b.shape[1] != 6 or b.dtype != np.float32:
            bad(f"boxes must be a (B, 6) float32 array, got {getattr(b, 'shape', None)} "
                f"{getattr(b, 'dtype', type(b).__name__)}")
        if not np.isfinite(b).all():
            bad("boxes contain non-finite values")
        if len(b) and ((b[:, 2] <= 0).any() or (b[:, 3] <= 0).any() or (b[:, 5] <= 0).any()):
            bad("box half extents and heights must be > 0")
        if len(self.box_kinds) != len(b):
            bad(f"box_kinds has {len(self.box_kinds)} entries for {len(b)} boxes")
        unknown = sorted(set(self.box_kinds) - set(BOX_KINDS))
        if unknown:
            bad(f"unknown box kinds {unknown}; allowed {BOX_KINDS}")
        occ = self.occupancy
        if not isinstance(occ, np.ndarray) or occ.ndim != 2 or occ.dtype != np.uint8 or min(occ.shape) < 1:
            bad(f"occupancy must be a non-empty (H, W) uint8 array, got {getattr(occ, 'shape', None)} "
                f"{getattr(occ, 'dtype', None)}")
        if ((occ != 0) & (occ != 1)).any():
            bad("occupancy values must be 0 (free) or 1 (blocked)")
        if np.asarray(self.grid_origin_xy).shape != (2,) or not np.isfinite(self.grid_origin_xy).all():
            bad(f"grid_origin_xy must be a finite (2,) array, got {self.grid_origin_xy!r}")
        if not (np.isfinite(self.resolution_m) and self.resolution_m > 0):
            bad(f"resolution_m must be > 0, got {self.resolution_m!r}")
        if not self.routes:
            bad("no routes")
        for i, r in enumerate(self.routes):
            if not isinstance(r, np.ndarray) or r.ndim != 2 or r.shape[1] != 2 or len(r) < 2:
                bad(f"routes[{i}] must be an (R>=2, 2) array, got {getattr(r, 'shape', None)}")
            if not np.isfinite(r).all():
                bad(f"routes[{i}] has non-finite points")
            if not self.is_free_xy(r).all():
                bad(f"routes[{i}] has points on blocked cells")
        sa = np.asarray(self.stream_axes)
        if sa.ndim != 3 or sa.shape[1:] != (2, 2):
            bad(f"stream_axes must be (S, 2, 2), got {sa.shape}")
        if not np.isfinite(sa).all():
            bad("stream_axes contain non-finite values (NaN or inf)")
        if len(sa) and (np.linalg.norm(sa[:, 1] - sa[:, 0], axis=-1) <= 1e-6).any():
            bad("stream_axes contain a zero-length axis (start == end)")
        lo = np.asarray(self.grid_origin_xy, np.float64)
        hi = lo + np.array(occ.shape[::-1], np.float64) * self.resolution_m
        if ((sa < lo) | (sa > hi)).any():
            bad(f"stream_axes have points outside the grid [{lo.tolist()}, {hi.tolist()}]")
        cw = np.asarray(self.corridor_widths_m)
        if cw.ndim != 1 or not np.isfinite(cw).all() or (cw <= 0).any():
            bad("corridor_widths_m must be a 1-D array of finite positive widths")
        if not np.isfinite(self.free_area_m2):
            bad(f"free_area_m2 must be finite, got {self.free_area_m2!r}")
        area = float((occ == 0).sum()) * self.resolution_m ** 2
        if not np.isclose(area, self.free_area_m2, rtol=1e-4, atol=1e-6):
            bad(f"free_area_m2={self.free_area_m2} does not match the occupancy grid ({area:.4f} m^2)")
