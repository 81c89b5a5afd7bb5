"""Procedural hallways: generator limits, CLI, USD authoring (metadata, collision API), read-back, bad stages."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pxr = pytest.importorskip("pxr")
from pxr import Sdf, Usd, UsdGeom, UsdPhysics  # noqa: E402

from scenes_usd.generate import (ROUTE_CLEAR_HALF_WIDTH_M, _sample_polyline, generate_layout,  # noqa: E402
                                 generate_set, main)
from scenes_usd.layout import KINDS, distance_to_box_m, polyline_length_m  # noqa: E402
from scenes_usd.usd_io import StageError, load_layouts, read_stage, write_stage  # noqa: E402
from usd_fixtures import edited_stage  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def cli_dir(tmp_path_factory):
    """The real CLI, run once in a subprocess: --count 8 --seed 1."""
    out = tmp_path_factory.mktemp("stages")
    r = subprocess.run([sys.executable, "-m", "scenes_usd.generate", "--count", "8", "--seed", "1", "--out", str(out)],
                       cwd=REPO, capture_output=True, text=True, timeout=120,
                       env={**os.environ, "PYTHONPATH": str(REPO)})
    assert r.returncode == 0, r.stderr
    assert r.stdout.count("wrote ") == 8
    return out


@pytest.fixture(scope="module")
def many_layouts():
    return generate_set(40, seed=11)


def _stage_files(d):
    return sorted(Path(d).glob("hallway_*.usda"))


def test_cli_writes_openable_stages_of_several_kinds(cli_dir):
    files = _stage_files(cli_dir)
    assert [f.name for f in files] == [f"hallway_{i:03d}.usda" for i in range(8)]
    kinds = set()
    for f in files:
        stage = Usd.Stage.Open(str(f))
        assert stage is not None
        kinds.add(stage.GetPrimAtPath("/World/Hallway/NavGrid").GetAttribute("warpcrowd:kind").Get())
    assert len(kinds) >= 3


def test_same_seed_same_bytes_different_seed_different(cli_dir, tmp_path, capsys):
    assert main(["--count", "8", "--seed", "1", "--out", str(tmp_path / "a")]) == 0
    assert main(["--count", "8", "--seed", "2", "--out", str(tmp_path / "b")]) == 0
    assert "wrote" in capsys.readouterr().out
    for f in _stage_files(cli_dir):
        assert (tmp_path / "a" / f.name).read_bytes() == f.read_bytes()
        assert (tmp_path / "b" / f.name).read_bytes() != f.read_bytes()


def test_stage_metadata_and_collision_api(cli_dir):
    for f in _stage_files(cli_dir):
        stage = Usd.Stage.Open(str(f))
        assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
        assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
        assert stage.GetDefaultPrim().GetPath() == Sdf.Path("/World")
        assert stage.GetPrimAtPath("/World").GetAttribute("warpcrowd:schemaVersion").Get() == 1
        cubes = [p for p in stage.GetPrimAtPath("/World/Hallway").GetChildren() if p.IsA(UsdGeom.Cube)]
        assert any(p.GetName() == "floor" for p in cubes) and len(cubes) >= 5
        for p in cubes:
            assert p.HasAPI(UsdPhysics.CollisionAPI), p.GetPath()
            assert p.GetAttribute("warpcrowd:kind").Get() in ("wall", "pillar", "bench", "recess", "floor")


def test_read_stage_round_trip(cli_dir):
    expected = generate_set(8, seed=1)
    got = load_layouts(_stage_files(cli_dir))
    for a, b in zip(expected, got):
        assert (a.name, a.kind) == (b.name, b.kind)
        assert a.boxes.shape == b.boxes.shape
        np.testing.assert_allclose(b.boxes, a.boxes, atol=1e-5)
        assert a.box_kinds == b.box_kinds
        assert b.occupancy.dtype == np.uint8 and np.array_equal(a.occupancy, b.occupancy)
        np.testing.assert_allclose(b.grid_origin_xy, a.grid_origin_xy, atol=1e-12)
        assert b.resolution_m == a.resolution_m
        assert len(a.routes) == len(b.routes)
        for ra, rb in zip(a.routes, b.routes):
            np.testing.assert_array_equal(ra, rb)
        np.testing.assert_array_equal(a.stream_axes, b.stream_axes)
        np.testing.assert_array_equal(a.corridor_widths_m, b.corridor_widths_m)
        assert b.free_area_m2 == pytest.approx(a.free_area_m2)


def test_yawed_box_round_trip(tmp_path):
    layout = generate_layout(3, "straight", with_obstacles=False)
    extra = np.array([[0.0, 0.0, 0.3, 0.1, 0.7, 1.0]], np.float32)
    layout.boxes = np.concatenate([layout.boxes, extra])
    layout.box_kinds = layout.box_kinds + ["bench"]
    back = read_stage(write_stage(layout, tmp_path / "yaw.usda"))
    np.testing.assert_allclose(back.boxes, layout.boxes, atol=1e-5)


# --------------------------------------------------------------------------------------------- bad stages
@pytest.mark.parametrize("case", ["missing", "truncated", "garbage", "empty", "no_navgrid", "no_hallway",
                                  "schema_version", "up_axis", "meters_per_unit", "occupancy_shape", "tilted"])
def test_bad_stage_gives_stage_error_naming_file(cli_dir, tmp_path, case):
    good = _stage_files(cli_dir)[0]
    path = tmp_path / f"{case}.usda"
    if case == "missing":
        pass
    elif case == "truncated":
        path.write_bytes(good.read_bytes()[: len(good.read_bytes()) // 2])
    elif case == "garbage":
        path.write_bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    elif case == "empty":
        path.write_bytes(b"")
    elif case == "no_navgrid":
        edited_stage(good, path, lambda s: s.RemovePrim("/World/Hallway/NavGrid"))
    elif case == "no_hallway":
        edited_stage(good, path, lambda s: s.RemovePrim("/World/Hallway"))
    elif case == "schema_version":
        edited_stage(good, path, lambda s: s.GetPrimAtPath("/World").GetAttribute("warpcrowd:schemaVersion").Set(2))
    elif case == "up_axis":
        edited_stage(good, path, lambda s: UsdGeom.SetStageUpAxis(s, UsdGeom.Tokens.y))
    elif case == "meters_per_unit":
        edited_stage(good, path, lambda s: UsdGeom.SetStageMetersPerUnit(s, 0.01))
    elif case == "occupancy_shape":
        from pxr import Gf
        edited_stage(good, path, lambda s: s.GetPrimAtPath("/World/Hallway/NavGrid")
                      .GetAttribute("warpcrowd:occupancyShape").Set(Gf.Vec2i(3, 7)))
    elif case == "tilted":
        def tilt(s):
            prim = next(p for p in s.GetPrimAtPath("/World/Hallway").GetChildren()
                        if p.IsA(UsdGeom.Cube) and p.GetName() != "floor")
            UsdGeom.Xformable(prim).AddRotateXOp(opSuffix="tilt").Set(10.0)
        edited_stage(good, path, tilt)
    with pytest.raises(StageError) as info:
        read_stage(path)
    assert str(path) in str(info.value)
    assert isinstance(info.value, ValueError)


# --------------------------------------------------------------------------------------------- generator
def test_generator_limits(many_layouts):
    for layout in many_layouts:
        assert layout.kind in KINDS
        assert ((layout.corridor_widths_m >= 1.8) & (layout.corridor_widths_m <= 4.0)).all()
        assert len(layout.boxes) <= 24
        assert 15.0 <= layout.free_area_m2 <= 40.0, (layout.name, layout.free_area_m2)
        assert layout.boxes.dtype == np.float32 and layout.boxes.shape[1] == 6
        walls = layout.boxes[np.array(layout.box_kinds) == "wall"]
        assert np.allclose(np.minimum(walls[:, 2], walls[:, 3]), 0.1) and np.allclose(walls[:, 5], 2.5)
        for route in layout.routes:
            assert polyline_length_m(route) >= 7.0
            pts = _sample_polyline(route.astype(np.float64), 0.02)
            assert layout.is_free_xy(pts).all(), layout.name                      # the route lies on free cells
            clear = min(distance_to_box_m(pts, b).min() for b in layout.boxes)
            assert clear >= ROUTE_CLEAR_HALF_WIDTH_M - 1e-4                        # >= 1.2 m free width
        for a, b in layout.stream_axes:
            assert layout.is_free_xy(np.linspace(a, b, 50)).all()
        occ_area = (layout.occupancy == 0).sum() * layout.resolution_m ** 2
        assert layout.free_area_m2 == pytest.approx(occ_area)
        assert layout.occupancy[0].all() and layout.occupancy[-1].all()           # outside is blocked
        assert layout.occupancy[:, 0].all() and layout.occupancy[:, -1].all()
    kinds_of_boxes = {k for layout in many_layouts for k in layout.box_kinds}
    assert kinds_of_boxes == {"wall", "pillar", "bench", "recess"}


def test_kinds_mixed_in_every_window_and_sets_extend():
    layouts = generate_set(24, seed=7)
    kinds = [layout.kind for layout in layouts]
    for i in range(len(kinds) - 7):
        assert len(set(kinds[i:i + 8])) >= 3
    short = generate_set(5, seed=7)
    for a, b in zip(short, layouts):
        assert np.array_equal(a.boxes, b.boxes) and np.array_equal(a.occupancy, b.occupancy)


def test_generate_layout_seeded_and_every_kind():
    for kind in KINDS:
        a, b = generate_layout(5, kind), generate_layout(5, kind)
        assert np.array_equal(a.boxes, b.boxes) and np.array_equal(a.occupancy, b.occupancy)
        c = generate_layout(6, kind)
        assert not (a.boxes.shape == c.boxes.shape and np.array_equal(a.boxes, c.boxes))
        bare = generate_layout(5, kind, with_obstacles=False)
        assert set(bare.box_kinds) == {"wall"}


def test_generator_errors():
    with pytest.raises(ValueError, match="unknown hallway kind"):
        generate_layout(0, "spiral")
    with pytest.raises(ValueError, match="max_boxes=8 is too small"):
        generate_layout(0, "crossing", max_boxes=8)
    with pytest.raises(ValueError, match="count must be >= 1"):
        generate_set(0, 1)


@pytest.mark.parametrize("args, message", [(["--count", "0", "--out", "x"], "must be >= 1"),
                                           (["--count", "two", "--out", "x"], "expected an integer"),
                                           (["--count", "2"], "--out"),
                                           (["--count", "2", "--seed", "-1", "--out", "x"], "--seed")])
def test_cli_bad_arguments(args, message, capsys):
    with pytest.raises(SystemExit) as info:
        main(args)
    assert info.value.code == 2
    assert message in capsys.readouterr().err


def test_validate_names_the_problem():
    layout = generate_layout(1, "straight")
    layout.box_kinds = layout.box_kinds[:-1]
    with pytest.raises(ValueError, match="box_kinds has"):
        layout.validate()
    layout = generate_layout(1, "straight")
    layout.free_area_m2 += 5.0
    with pytest.raises(ValueError, match="free_area_m2"):
        layout.validate()
    layout = generate_layout(1, "straight")
    layout.routes = [np.array([[100.0, 100.0], [101.0, 100.0]], np.float32)]
    with pytest.raises(ValueError, match="blocked cells"):
        layout.validate()


def test_scenes_usd_imports_nothing_from_warpcrowd():
    for f in (REPO / "scenes_usd").glob("*.py"):
        tree = ast.parse(f.read_text())
        for node in ast.walk(tree):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            assert not any(n.split(".")[0] == "warpcrowd" for n in names), f


def test_layout_cache_roundtrip_and_invalidation(tmp_path):
    """The pxr-free cache returns exactly what read_stage did, and is ignored once the stage changes."""
    from scenes_usd.cache import read_cache, write_cache
    from scenes_usd.generate import generate_layout
    from scenes_usd.usd_io import read_stage, write_stage

    p = tmp_path / "h.usda"
    write_stage(generate_layout(4), p)
    lay = read_stage(p)
    write_cache(p, lay)
    back = read_cache(p)
    assert back is not None and back.name == lay.name and back.kind == lay.kind
    np.testing.assert_array_equal(back.boxes, lay.boxes)
    np.testing.assert_array_equal(back.occupancy, lay.occupancy)
    assert len(back.routes) == len(lay.routes) and back.box_kinds == lay.box_kinds
    p.write_text(p.read_text() + "\n")
    assert read_cache(p) is None
