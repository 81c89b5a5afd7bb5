"""Global planner: A* optimality against an independent Dijkstra, inflation, and the episode table."""

from __future__ import annotations

import dataclasses
import heapq
import math

import numpy as np
import pytest

from scenes_usd.generate import generate_set
from scenes_usd.layout import point_at_arclength, polyline_length_m, project_to_polyline
from warpcrowd.planner import (EpisodeTable, NoPathError, astar, build_episode_table, inflate, plan_path,
                               radius_cells)

SQRT2 = math.sqrt(2.0)


def dijkstra_length(blocked: np.ndarray, start, goal) -> float | None:
    """Reference: plain Dijkstra over the same 8-connected moves (no corner cutting)."""
    h, w = blocked.shape
    dist = {tuple(start): 0.0}
    heap = [(0.0, tuple(start))]
    done = set()
    while heap:
        d, (r, c) = heapq.heappop(heap)
        if (r, c) in done:
            continue
        done.add((r, c))
        if (r, c) == tuple(goal):
            return d
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                nr, nc = r + dr, c + dc
                if (dr, dc) == (0, 0) or not (0 <= nr < h and 0 <= nc < w) or blocked[nr, nc]:
                    continue
                if dr and dc and (blocked[r, nc] or blocked[nr, c]):
                    continue
                nd = d + (SQRT2 if dr and dc else 1.0)
                if nd < dist.get((nr, nc), math.inf):
                    dist[(nr, nc)] = nd
                    heapq.heappush(heap, (nd, (nr, nc)))
    return None


def path_cost(blocked, path) -> float:
    total = 0.0
    for (r0, c0), (r1, c1) in zip(path[:-1], path[1:]):
        dr, dc = r1 - r0, c1 - c0
        assert max(abs(dr), abs(dc)) == 1, "steps must be to 8-neighbours"
        assert not blocked[r1, c1]
        if dr and dc:
            assert not blocked[r0, c1] and not blocked[r1, c0], "corner cut"
        total += SQRT2 if dr and dc else 1.0
    return total


def test_astar_analytic_lengths():
    free = np.zeros((10, 12), bool)
    path = astar(free, (0, 0), (5, 9))
    assert path[0] == (0, 0) and path[-1] == (5, 9)
    assert path_cost(free, path) == pytest.approx(5 * SQRT2 + 4)
    assert astar(free, (3, 3), (3, 3)) == [(3, 3)]
    # a wall across the grid with a one-cell gap at its top end: go round through the gap
    wall = np.zeros((7, 7), bool)
    wall[1:, 3] = True
    path = astar(wall, (6, 0), (6, 6))
    # up the left side to row 1 (no corner cutting round the wall end), through (0, 3), down again
    assert path_cost(wall, path) == pytest.approx(dijkstra_length(wall, (6, 0), (6, 6)))
    assert (0, 3) in path


@pytest.mark.parametrize("seed", range(6))
def test_astar_matches_dijkstra_on_random_grids(seed):
    rng = np.random.default_rng(seed)
    blocked = rng.random((30, 40)) < 0.3
    for _ in range(5):
        s = tuple(int(v) for v in rng.integers((0, 0), blocked.shape))
        g = tuple(int(v) for v in rng.integers((0, 0), blocked.shape))
        blocked[s] = blocked[g] = False
        ref = dijkstra_length(blocked, s, g)
        path = astar(blocked, s, g)
        if ref is None:
            assert path is None
        else:
            assert path[0] == s and path[-1] == g
            assert path_cost(blocked, path) == pytest.approx(ref, abs=1e-9)


def test_astar_errors_and_no_path():
    grid = np.zeros((5, 5), bool)
    with pytest.raises(ValueError, match="outside the 5 x 5 grid"):
        astar(grid, (0, 0), (5, 1))
    with pytest.raises(ValueError, match="start cell"):
        astar(grid, (-1, 0), (1, 1))
    grid[:, 2] = True
    assert astar(grid, (0, 0), (0, 4)) is None
    assert astar(grid, (0, 2), (0, 0)) is None                      # blocked start


def test_inflate_is_a_disc():
    occ = np.zeros((9, 9), np.uint8)
    occ[4, 4] = 1
    out = inflate(occ, 2)
    assert out.sum() == 13                                          # cells with dr^2 + dc^2 <= 4
    assert out[4, 2] and out[2, 4] and out[3, 3] and not out[2, 3]
    assert np.array_equal(inflate(occ, 0), occ.astype(bool))


@pytest.fixture(scope="module")
def layouts():
    return generate_set(8, seed=3)


@pytest.fixture(scope="module")
def table(layouts):
    return build_episode_table(layouts, episodes_per_layout=32, goal_distance_m=5.0, robot_radius_m=0.3, seed=0)


def test_table_shapes_and_dtypes(table, layouts):
    L, E, P = len(layouts), 32, 64
    assert table.start_xy.shape == (L, E, 2) and table.goal_xy.shape == (L, E, 2)
    assert table.start_yaw.shape == (L, E) and table.path_xy.shape == (L, E, P, 2)
    assert table.path_len.dtype == np.int32 and table.path_xy.dtype == np.float32
    for name, a in table.arrays().items():
        assert a.flags["C_CONTIGUOUS"], name
        assert a.dtype in (np.float32, np.int32), name
    assert table.build_time_s > 0
    assert table.layout_names == [layout.name for layout in layouts]


def _on_free(blocked, layout, xy):
    rc = layout.world_to_cell(xy)
    h, w = blocked.shape
    inside = (rc[:, 0] >= 0) & (rc[:, 0] < h) & (rc[:, 1] >= 0) & (rc[:, 1] < w)
    return inside.all() and not blocked[rc[:, 0], rc[:, 1]].any()


def test_paths_free_reach_goal_and_goal_is_ahead_along_route(table, layouts):
    for li, layout in enumerate(layouts):
        res = layout.resolution_m
        blocked = inflate(layout.occupancy, radius_cells(0.3, res))
        occ_blocked = np.argwhere(layout.occupancy == 1)
        occ_xy = layout.grid_origin_xy + (occ_blocked[:, ::-1] + 0.5) * res
        for e in range(table.episodes_per_layout):
            n = int(table.path_len[li, e])
            path = table.path_xy[li, e, :n].astype(np.float64)
            assert 2 <= n <= table.max_path_points
            assert (table.path_xy[li, e, n:] == table.path_xy[li, e, n - 1]).all()       # padding
            # every point and the segments between them, sampled every 1 cm, on free inflated cells
            fine = np.concatenate([p + (q - p) * np.linspace(0, 1, int(np.linalg.norm(q - p) / 0.01) + 2)[:, None]
                                   for p, q in zip(path[:-1], path[1:])])
            assert _on_free(blocked, layout, fine), (layout.name, e)
            np.testing.assert_allclose(path[0], table.start_xy[li, e], atol=1e-5)
            assert np.linalg.norm(path[-1] - table.goal_xy[li, e]) <= res               # within one cell
            assert table.path_length_m[li, e] == pytest.approx(polyline_length_m(path), rel=1e-4)
            # goal ~5 m of arc length ahead of the start along its route
            route = layout.routes[table.route_index[li, e]].astype(np.float64)
            s0 = project_to_polyline(route, table.start_xy[li, e])
            s1 = project_to_polyline(route, table.goal_xy[li, e])
            assert s1 - s0 == pytest.approx(5.0, rel=0.1), (layout.name, e)
            _, tangent = point_at_arclength(route, table.start_arclength_m[li, e])
            assert table.start_yaw[li, e] == pytest.approx(math.atan2(tangent[1], tangent[0]), abs=1e-5)
            # start kept >= robot radius + 0.2 m from walls and obstacles (blocked cells as squares)
            d = np.maximum(np.abs(occ_xy - table.start_xy[li, e]) - res / 2, 0.0)
            assert np.sqrt((d ** 2).sum(axis=1)).min() >= 0.5 - 1e-6


def test_plan_path_no_path_is_a_clear_error(layouts):
    layout = layouts[0]
    route = layout.route
    # two free islands (around the route's ends), everything else blocked: both ends free, no path
    rows, cols = np.indices(layout.occupancy.shape)
    centres = layout.cell_to_world(np.stack([rows, cols], axis=-1))
    near = lambda p: np.linalg.norm(centres - p, axis=-1) < 0.8          # noqa: E731
    walled = dataclasses.replace(layout, occupancy=(~(near(route[0]) | near(route[-1]))).astype(np.uint8))
    blocked = inflate(walled.occupancy, radius_cells(0.3, layout.resolution_m))
    assert not blocked[tuple(layout.world_to_cell(route[0]))] and not blocked[tuple(layout.world_to_cell(route[-1]))]
    with pytest.raises(NoPathError, match="no collision-free path"):
        plan_path(walled, route[0], route[-1])
    with pytest.raises(ValueError, match="outside"):
        plan_path(layout, route[0], (1e3, 1e3))


def test_plan_path_resampled_uniformly(layouts):
    layout = layouts[1]
    path = plan_path(layout, layout.route[0], layout.route[-1], spacing_m=0.25)
    steps = np.linalg.norm(np.diff(path, axis=0), axis=1)
    assert (steps <= 0.25 + 1e-5).all()
    assert np.median(steps) == pytest.approx(0.25, abs=1e-4)


def test_table_errors(layouts):
    with pytest.raises(ValueError, match="max_path_points"):
        build_episode_table(layouts[:1], episodes_per_layout=2, max_path_points=5)
    with pytest.raises(ValueError, match="no route is at least"):
        build_episode_table(layouts[:1], episodes_per_layout=2, goal_distance_m=30.0)
    t = build_episode_table(layouts[:2], episodes_per_layout=4, seed=5)
    t2 = build_episode_table(layouts[:2], episodes_per_layout=4, seed=5)
    assert isinstance(t, EpisodeTable) and np.array_equal(t.path_xy, t2.path_xy)


def test_path_right_normals_point_right_of_the_path_and_cover_the_padding():
    """An L path (east, then north) padded with its last point: right of east is -y, right of north is +x, the
    corner's central difference lies between them, and the padding repeats the last segment's normal."""
    from warpcrowd.planner import path_right_normals

    path = np.array([[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [1.0, 2.0], [1.0, 2.0], [1.0, 2.0]],
                     [[0.0, 0.0]] * 6])
    nrm = path_right_normals(path, np.array([4, 1]))
    s = math.sqrt(0.5)
    np.testing.assert_allclose(nrm[0], [[0, -1], [s, -s], [1, 0], [1, 0], [1, 0], [1, 0]], atol=1e-6)
    np.testing.assert_allclose(nrm[1], 0.0)                      # a one-point path has no direction
