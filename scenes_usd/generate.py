"""Seeded procedural hallways (straight, L-bend, T-junction, crossing) and the CLI that writes them as USD.

A hallway is a union of axis-aligned free rectangles: one per arm (from the junction centre to the end
wall) plus the junction square. Walls (0.2 m thick, 2.5 m high) are boxes along every edge of the union's
boundary, so doorway recesses (a 1.0 x 0.4 m free rectangle behind a wall) split the wall into segments
by themselves. Optional pillars and benches stand against the walls, never closer than 0.6 m to any
route, so at least 1.2 m of free width is left everywhere along every route.

Size limits (the crowd is spawned at up to 2 persons/m^2 into at most 64 slots): arms are drawn at
5-7 m (straight corridors 10-12 m long) and then shortened uniformly until the free area is <= 32 m^2;
route arms never go below 4.2 m (routes >= 7.2 m with 0.6 m end margins) and side arms never below
1 m beyond the crossing corridor, so the widest T-junctions and crossings reach up to 40 m^2.

Same seed -> same layout -> byte-identical stage; only ``numpy.random.default_rng(seed)`` is used.

CLI::

    python -m scenes_usd.generate --count 8 --seed 1 --out stages/
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from scenes_usd.layout import KINDS, HallwayLayout, distance_to_box_m, points_in_boxes, polyline_length_m

WALL_THICKNESS_M = 0.2
WALL_HEIGHT_M = 2.5
WIDTH_RANGE_M = (1.8, 4.0)
ARM_RANGE_M = (5.0, 7.0)                 # junction centre to end wall (L, T, crossing)
STRAIGHT_HALF_LENGTH_RANGE_M = (5.0, 6.0)  # straight corridors 10-12 m long
ROUTE_END_MARGIN_M = 0.6                 # route ends this far from the end walls
MIN_ROUTE_ARM_M = 4.2
MIN_SIDE_ARM_BEYOND_M = 1.0              # a side arm reaches at least this far past the crossing corridor
TARGET_FREE_AREA_M2 = 32.0
MAX_FREE_AREA_M2 = 40.0
MIN_FREE_AREA_M2 = 15.0
MIN_ROUTE_LENGTH_M = 7.0
ROUTE_CLEAR_HALF_WIDTH_M = 0.6           # obstacles keep this far from every route (1.2 m free width)
PILLAR_SIDE_RANGE_M = (0.3, 0.5)
BENCH_SIZE_M = (1.5, 0.4, 0.45)          # length along the wall, depth, height
RECESS_SIZE_M = (1.0, 0.4)               # width along the wall, depth behind it
RECESS_END_MARGIN_M = 0.8                # recesses keep this far from the ends of a wall
OBSTACLE_END_MARGIN_M = 0.3
OBSTACLE_GAP_M = 0.3                     # between obstacles, and between an obstacle and a recess

_DIRS = {"+x": (1.0, 0.0), "-x": (-1.0, 0.0), "+y": (0.0, 1.0), "-y": (0.0, -1.0)}
_ARMS = {"straight": ("-x", "+x"), "l_bend": ("+x", "+y"), "t_junction": ("-x", "+x", "-y"),
         "crossing": ("-x", "+x", "-y", "+y")}
_PRIMARY = {"straight": ("-x", "+x"), "l_bend": ("+x", "+y"), "t_junction": ("-y", "-x"),
            "crossing": ("-x", "+x")}


# --------------------------------------------------------------------------------------------- geometry
def _arm_rect(arm: str, length_m: float, wx: float, wy: float) -> tuple:
    """Free rectangle ``(xmin, ymin, xmax, ymax)`` of an arm from the junction centre to its end wall."""
    if arm == "+x":
        return (0.0, -wx / 2, length_m, wx / 2)
    if arm == "-x":
        return (-length_m, -wx / 2, 0.0, wx / 2)
    if arm == "+y":
        return (-wy / 2, 0.0, wy / 2, length_m)
    return (-wy / 2, -length_m, wy / 2, 0.0)


def _free_rects(kind: str, arms: dict, wx: float, wy: float) -> np.ndarray:
    rects = [_arm_rect(a, l, wx, wy) for a, l in arms.items()]
    if kind != "straight":
        rects.append((-wy / 2, -wx / 2, wy / 2, wx / 2))         # junction square
    return np.round(np.asarray(rects, dtype=np.float64), 6)        # micrometre grid: shared edges coincide


def _union_cells(rects: np.ndarray):
    """Coordinate-compressed union: edges ``xs``, ``ys`` and ``inside[j, i]`` for cell (xs[i:i+2], ys[j:j+2])."""
    xs, ys = np.unique(rects[:, [0, 2]]), np.unique(rects[:, [1, 3]])
    cx, cy = 0.5 * (xs[:-1] + xs[1:]), 0.5 * (ys[:-1] + ys[1:])
    inside = np.zeros((len(cy), len(cx)), dtype=bool)
    for x0, y0, x1, y1 in rects:
        inside |= ((cy >= y0) & (cy <= y1))[:, None] & ((cx >= x0) & (cx <= x1))[None, :]
    return xs, ys, inside


def _union_area_m2(rects: np.ndarray) -> float:
    xs, ys, inside = _union_cells(rects)
    return float((np.outer(np.diff(ys), np.diff(xs)) * inside).sum())


def _points_in_rects(xy: np.ndarray, rects: np.ndarray) -> np.ndarray:
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    ok = np.zeros(len(xy), dtype=bool)
    for x0, y0, x1, y1 in rects:
        ok |= (xy[:, 0] >= x0) & (xy[:, 0] <= x1) & (xy[:, 1] >= y0) & (xy[:, 1] <= y1)
    return ok


def _boundary_segments(rects: np.ndarray) -> list[dict]:
    """Maximal straight edges of the union's boundary.

    Each segment: ``p0``, ``p1`` (ordered by increasing coordinate), outward ``normal`` (away from the
    free side) and whether each end is a convex corner (the wall box must then reach t further to close
    the corner) or a concave one (the perpendicular wall closes it).
    """
    xs, ys, inside = _union_cells(rects)
    segs = []
    for axis in (0, 1):                      # 0: horizontal edges (lines y = ys[j]), 1: vertical edges
        grid = inside if axis == 0 else inside.T          # rows: across the lines, cols: along them
        lines, along = (ys, xs) if axis == 0 else (xs, ys)
        pad = np.pad(grid, 1)
        for j in range(len(lines)):
            lo, hi = pad[j, 1:-1], pad[j + 1, 1:-1]       # cells below / above line j
            kind = np.where(lo & ~hi, 1, np.where(hi & ~lo, -1, 0))
            i = 0
            while i < len(kind):
                if kind[i] == 0:
                    i += 1
                    continue
                i0, k = i, kind[i]
                while i + 1 < len(kind) and kind[i + 1] == k:
                    i += 1
                in_row = j if k == 1 else j + 1               # padded row of the free side
                convex0, convex1 = not pad[in_row, i0], not pad[in_row, i + 2]
                a0, a1, c = along[i0], along[i + 1], lines[j]
                p0, p1 = ((a0, c), (a1, c)) if axis == 0 else ((c, a0), (c, a1))
                normal = (0.0, float(k)) if axis == 0 else (float(k), 0.0)
                segs.append(dict(p0=np.array(p0), p1=np.array(p1), normal=np.array(normal),
                                 convex=(convex0, convex1)))
                i += 1
    return segs


def _wall_box(seg: dict) -> np.ndarray:
    """Box row for the wall standing on the outer side of a boundary segment."""
    t = WALL_THICKNESS_M
    p0, p1, n = seg["p0"], seg["p1"], seg["normal"]
    d = (p1 - p0) / np.linalg.norm(p1 - p0)
    a = p0 - d * t * seg["convex"][0]
    b = p1 + d * t * seg["convex"][1]
    c = 0.5 * (a + b) + n * t / 2
    half_along = 0.5 * np.linalg.norm(b - a)
    hx, hy = (half_along, t / 2) if abs(d[0]) > 0.5 else (t / 2, half_along)
    return np.array([c[0], c[1], hx, hy, 0.0, WALL_HEIGHT_M])


def _aabb(box: np.ndarray) -> np.ndarray:
    """``(xmin, ymin, xmax, ymax)`` of a box footprint (any yaw)."""
    cx, cy, hx, hy, yaw, _ = box
    ex = abs(math.cos(yaw)) * hx + abs(math.sin(yaw)) * hy
    ey = abs(math.sin(yaw)) * hx + abs(math.cos(yaw)) * hy
    return np.array([cx - ex, cy - ey, cx + ex, cy + ey])


def _rect_gap_m(a: np.ndarray, b: np.ndarray) -> float:
    """Distance between two axis-aligned rectangles (0 when they touch or overlap)."""
    dx = max(a[0] - b[2], b[0] - a[2], 0.0)
    dy = max(a[1] - b[3], b[1] - a[3], 0.0)
    return math.hypot(dx, dy)


def _sample_polyline(points: np.ndarray, step_m: float = 0.02) -> np.ndarray:
    out = [points[:1]]
    for p, q in zip(points[:-1], points[1:]):
        n = max(1, int(math.ceil(np.linalg.norm(q - p) / step_m)))
        out.append(p + (q - p) * (np.arange(1, n + 1) / n)[:, None])
    return np.concatenate(out)


# --------------------------------------------------------------------------------------------- generator
def _draw_shape(rng: np.random.Generator, kind: str):
    """Widths and arm lengths within the free-area budget. Returns (wx, wy, arms dict, widths list)."""
    arm_names = _ARMS[kind]
    primary = _PRIMARY[kind]
    for _ in range(200):
        wx = float(rng.uniform(*WIDTH_RANGE_M))
        wy = wx if kind == "l_bend" else float(rng.uniform(*WIDTH_RANGE_M))
        rng_arm = STRAIGHT_HALF_LENGTH_RANGE_M if kind == "straight" else ARM_RANGE_M
        drawn = {a: float(rng.uniform(*rng_arm)) for a in arm_names}
        if kind == "straight":
            wy = 0.0
        mins = {}
        for a in arm_names:
            perp_half = (wy if a in ("+x", "-x") else wx) / 2
            mins[a] = MIN_ROUTE_ARM_M if a in primary else perp_half + MIN_SIDE_ARM_BEYOND_M
        mins = {a: min(mins[a], drawn[a]) for a in arm_names}
        area_max = _union_area_m2(_free_rects(kind, drawn, wx, wy))
        area_min = _union_area_m2(_free_rects(kind, mins, wx, wy))
        if area_min > MAX_FREE_AREA_M2 - 1.2:          # room for two recesses (0.4 m^2 each) + rounding
            continue                                    # too wide for the budget: draw the widths again
        if area_max <= TARGET_FREE_AREA_M2:
            lam = 1.0
        elif area_min >= TARGET_FREE_AREA_M2:
            lam = 0.0
        else:                                           # area is linear in the arm lengths
            lam = (TARGET_FREE_AREA_M2 - area_min) / (area_max - area_min)
        arms = {a: mins[a] + lam * (drawn[a] - mins[a]) for a in arm_names}
        widths = [wx] if kind in ("straight", "l_bend") else [wx, wy]
        return wx, wy, arms, widths
    raise RuntimeError(f"could not draw a {kind} hallway within {MAX_FREE_AREA_M2} m^2")  # not reached


def _routes_and_streams(kind: str, arms: dict, wx: float, wy: float):
    m = ROUTE_END_MARGIN_M
    ends = {a: np.array(_DIRS[a]) * (arms[a] - m) for a in arms}

    def route(a, b):
        if np.dot(_DIRS[a], _DIRS[b]) < -0.5:          # opposite arms: straight through
            return np.array([ends[a], ends[b]])
        return np.array([ends[a], (0.0, 0.0), ends[b]])

    first = _PRIMARY[kind]
    pairs = [first, first[::-1]] + [(a, b) for a in arms for b in arms
                                    if a != b and (a, b) not in (first, first[::-1])]
    routes = [route(a, b) for a, b in pairs]
    routes = [r for i, r in enumerate(routes) if i < 2 or polyline_length_m(r) >= MIN_ROUTE_LENGTH_M]
    streams = []
    for axis, (pos, neg), half_perp in ((0, ("+x", "-x"), wy / 2), (1, ("+y", "-y"), wx / 2)):
        if pos not in arms and neg not in arms:
            continue
        hi = arms[pos] - m if pos in arms else max(half_perp - m, 0.0)
        lo = -(arms[neg] - m) if neg in arms else -max(half_perp - m, 0.0)
        e = np.zeros(2)
        e[axis] = 1.0
        streams.append(np.array([e * lo, e * hi]))
    return routes, streams


def _place_obstacles(rng, base_rects, routes, budget_boxes):
    """Recess rectangles and pillar/bench boxes along the base walls; all checks are geometric."""
    segs = _boundary_segments(base_rects)
    route_pts = [_sample_polyline(r) for r in routes]
    recesses, obstacles, kinds = [], [], []
    n_recess, n_bench, n_pillar = (int(rng.integers(0, 3)), int(rng.integers(0, 3)), int(rng.integers(0, 4)))
    plan = ["recess"] * n_recess + ["bench"] * n_bench + ["pillar"] * n_pillar
    used = 0
    for what in plan:
        cost = 4 if what == "recess" else 1            # a recess splits one wall and adds three walls
        if used + cost > budget_boxes:
            continue
        for _try in range(40):
            seg = segs[int(rng.integers(len(segs)))]
            p0, p1, n = seg["p0"], seg["p1"], seg["normal"]
            seg_len = float(np.linalg.norm(p1 - p0))
            d = (p1 - p0) / seg_len
            horizontal = abs(d[0]) > 0.5
            if what == "recess":
                length, margin = RECESS_SIZE_M[0], RECESS_END_MARGIN_M
            elif what == "bench":
                length, margin = BENCH_SIZE_M[0], OBSTACLE_END_MARGIN_M
            else:
                length, margin = float(rng.uniform(*PILLAR_SIDE_RANGE_M)), OBSTACLE_END_MARGIN_M
            if seg_len < length + 2 * margin:
                continue
            u = float(rng.uniform(margin + length / 2, seg_len - margin - length / 2))
            at = p0 + d * u
            if what == "recess":
                far = at + n * RECESS_SIZE_M[1]
                a, b = at - d * length / 2, far + d * length / 2
                rect = np.round(np.array([min(a[0], b[0]), min(a[1], b[1]), max(a[0], b[0]), max(a[1], b[1])]), 6)
                if any(_rect_gap_m(rect, r) < 2 * OBSTACLE_GAP_M for r in recesses):
                    continue
                recesses.append(rect)
                break
            if what == "bench":
                depth, height, gap = BENCH_SIZE_M[1], BENCH_SIZE_M[2], 0.0
                c = at - n * (gap + depth / 2)
                box = np.array([c[0], c[1], length / 2, depth / 2, 0.0 if horizontal else math.pi / 2, height])
            else:
                gap = float(rng.uniform(0.0, 0.15))
                c = at - n * (gap + length / 2)
                box = np.array([c[0], c[1], length / 2, length / 2, 0.0, WALL_HEIGHT_M])
            bb = _aabb(box)
            corners = np.array([[bb[0], bb[1]], [bb[2], bb[1]], [bb[0], bb[3]], [bb[2], bb[3]]])
            if not _points_in_rects(corners, base_rects).all():
                continue
            if any(_rect_gap_m(bb, r) < OBSTACLE_GAP_M for r in recesses):
                continue
            if any(_rect_gap_m(bb, _aabb(o)) < OBSTACLE_GAP_M for o in obstacles):
                continue
            if min(float(distance_to_box_m(p, box).min()) for p in route_pts) < ROUTE_CLEAR_HALF_WIDTH_M + 0.02:
                continue
            obstacles.append(box)
            kinds.append(what)
            break
        else:
            continue
        used += cost
    return recesses, obstacles, kinds


def _rasterize(rects, boxes, resolution_m):
    """Occupancy (1 = blocked) and origin of a grid covering all boxes with one cell of margin."""
    bbs = np.array([_aabb(b) for b in boxes])
    lo = np.floor(bbs[:, :2].min(axis=0) / resolution_m) * resolution_m - resolution_m
    hi = bbs[:, 2:].max(axis=0) + resolution_m
    w, h = (int(v) for v in np.ceil((hi - lo) / resolution_m - 1e-9))
    xs = lo[0] + (np.arange(w) + 0.5) * resolution_m
    ys = lo[1] + (np.arange(h) + 0.5) * resolution_m
    pts = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
    free = _points_in_rects(pts, rects) & ~points_in_boxes(pts, boxes)
    return (~free).reshape(h, w).astype(np.uint8), lo


def generate_layout(seed: int, kind: str | None = None, with_obstacles: bool = True, max_boxes: int = 24,
                    resolution_m: float = 0.1, name: str | None = None) -> HallwayLayout:
    """One hallway drawn from ``numpy.random.default_rng(seed)``; ``kind`` None draws it too.

    Raises ``ValueError`` for an unknown kind or a ``max_boxes`` too small for the kind's walls.
    """
    if kind is not None and kind not in KINDS:
        raise ValueError(f"unknown hallway kind {kind!r}; allowed {KINDS}")
    if not (isinstance(seed, (int, np.integer)) and seed >= 0):
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    rng = np.random.default_rng(int(seed))
    if kind is None:
        kind = KINDS[int(rng.integers(len(KINDS)))]
    wx, wy, arms, widths = _draw_shape(rng, kind)
    base = _free_rects(kind, arms, wx, wy)
    routes, streams = _routes_and_streams(kind, arms, wx, wy)
    n_walls = len(_boundary_segments(base))
    if n_walls > max_boxes:
        raise ValueError(f"max_boxes={max_boxes} is too small for a {kind} hallway: it needs {n_walls} walls")
    recesses, obstacles, obstacle_kinds = ([], [], [])
    if with_obstacles:
        recesses, obstacles, obstacle_kinds = _place_obstacles(rng, base, routes, max_boxes - n_walls)
    rects = np.concatenate([base, np.asarray(recesses).reshape(-1, 4)])
    boxes, box_kinds = [], []
    for seg in _boundary_segments(rects):
        boxes.append(_wall_box(seg))
        probe = 0.5 * (seg["p0"] + seg["p1"]) - seg["normal"] * 1e-3   # just inside the free side
        in_recess = any(r[0] <= probe[0] <= r[2] and r[1] <= probe[1] <= r[3] for r in recesses)
        box_kinds.append("recess" if in_recess else "wall")
    boxes += obstacles
    box_kinds += obstacle_kinds
    boxes = np.asarray(boxes, dtype=np.float64)

    # centre the hallway's free area on the origin
    shift = -0.5 * (rects[:, :2].min(axis=0) + rects[:, 2:].max(axis=0))
    rects = rects + np.tile(shift, 2)
    boxes[:, :2] += shift
    routes = [(r + shift).astype(np.float32) for r in routes]
    streams = (np.asarray(streams) + shift).astype(np.float32)
    occupancy, origin = _rasterize(rects, boxes, resolution_m)
    layout = HallwayLayout(
        name=name or f"{kind}_s{int(seed)}", kind=kind, boxes=boxes.astype(np.float32), box_kinds=box_kinds,
        occupancy=occupancy, grid_origin_xy=origin.astype(np.float64), routes=routes, stream_axes=streams,
        corridor_widths_m=np.asarray(widths, dtype=np.float32),
        free_area_m2=float((occupancy == 0).sum()) * resolution_m ** 2, resolution_m=float(resolution_m),
        seed=int(seed))
    _check_generated(layout, max_boxes)
    return layout


def _check_generated(layout: HallwayLayout, max_boxes: int) -> None:
    """The generator's promises; a failure here is a generator bug."""
    layout.validate()
    problems = []
    if len(layout.boxes) > max_boxes:
        problems.append(f"{len(layout.boxes)} boxes > max_boxes={max_boxes}")
    if not (MIN_FREE_AREA_M2 <= layout.free_area_m2 <= MAX_FREE_AREA_M2):
        problems.append(f"free area {layout.free_area_m2:.2f} m^2 outside [{MIN_FREE_AREA_M2}, {MAX_FREE_AREA_M2}]")
    for i, r in enumerate(layout.routes):
        if polyline_length_m(r) < MIN_ROUTE_LENGTH_M:
            problems.append(f"route {i} is {polyline_length_m(r):.2f} m < {MIN_ROUTE_LENGTH_M} m")
        pts = _sample_polyline(r.astype(np.float64), 0.05)
        clear = min(float(distance_to_box_m(pts, b).min()) for b in layout.boxes.astype(np.float64))
        if clear < ROUTE_CLEAR_HALF_WIDTH_M - 1e-4:
            problems.append(f"route {i} passes {clear:.3f} m from a box (< {ROUTE_CLEAR_HALF_WIDTH_M} m)")
    if problems:
        raise RuntimeError(f"generated layout {layout.name!r} (seed {layout.seed}) is invalid: "
                           + "; ".join(problems))


def generate_set(count: int, seed: int, with_obstacles: bool = True, max_boxes: int = 24,
                 resolution_m: float = 0.1) -> list[HallwayLayout]:
    """``count`` layouts named ``hallway_000``...; kinds go in shuffled blocks of all four kinds, so any
    8 consecutive layouts hold every kind. Layout i depends only on (seed, i): a longer set extends a
    shorter one."""
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    rng = np.random.default_rng(int(seed))
    layouts, block = [], []
    for i in range(count):
        if not block:
            block = [KINDS[k] for k in rng.permutation(len(KINDS))]
        kind = block.pop(0)
        layout_seed = int(rng.integers(0, 2**31 - 1))
        layouts.append(generate_layout(layout_seed, kind, with_obstacles, max_boxes, resolution_m,
                                       name=f"hallway_{i:03d}"))
    return layouts


# --------------------------------------------------------------------------------------------- CLI
def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {v}")
    return v


def _seed(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if not 0 <= v < 2**31:
        raise argparse.ArgumentTypeError(f"must be in [0, 2^31), got {v}")
    return v


def main(argv: list[str] | None = None) -> int:
    from scenes_usd.usd_io import write_stage

    p = argparse.ArgumentParser(prog="python -m scenes_usd.generate",
                                description="Write K seeded procedural hallway stages DIR/hallway_000.usda ...")
    p.add_argument("--count", type=_positive_int, required=True, help="number of stages (>= 1)")
    p.add_argument("--seed", type=_seed, default=0, help="generator seed (default 0)")
    p.add_argument("--out", type=Path, required=True, help="output directory (created if missing)")
    p.add_argument("--no-obstacles", action="store_true", help="walls only (no pillars, benches, recesses)")
    p.add_argument("--max-boxes", type=_positive_int, default=24, help="box budget per stage (default 24)")
    p.add_argument("--resolution", type=float, default=0.1, help="occupancy cell size [m] (default 0.1)")
    args = p.parse_args(argv)
    if not 0.02 <= args.resolution <= 0.5:
        p.error(f"--resolution must be in [0.02, 0.5] m, got {args.resolution}")
    if args.out.exists() and not args.out.is_dir():
        p.error(f"--out {args.out} exists and is not a directory")
    try:
        layouts = generate_set(args.count, args.seed, not args.no_obstacles, args.max_boxes, args.resolution)
    except ValueError as e:
        p.error(str(e))
    args.out.mkdir(parents=True, exist_ok=True)
    for i, layout in enumerate(layouts):
        path = args.out / f"hallway_{i:03d}.usda"
        write_stage(layout, path)
        print(f"wrote {path}  kind={layout.kind} boxes={len(layout.boxes)} "
              f"free_area={layout.free_area_m2:.1f} m^2 route={polyline_length_m(layout.route):.1f} m")
    return 0


if __name__ == "__main__":
    sys.exit(main())
