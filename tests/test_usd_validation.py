"""Bad hallway stages are refused with a StageError naming the prim / attribute, never silently accepted.

Each case authors a valid stage with the project's own writer, mutates one thing with pxr and reads it back.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pxr = pytest.importorskip("pxr")
from pxr import Gf, Sdf, UsdGeom, Vt  # noqa: E402

from scenes_usd.generate import generate_layout  # noqa: E402
from scenes_usd.layout import HallwayLayout  # noqa: E402
from scenes_usd.usd_io import StageError, read_stage, write_stage  # noqa: E402
from usd_fixtures import edited_stage  # noqa: E402

NAV = "/World/Hallway/NavGrid"
NAN = float("nan")


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    """A valid T-junction stage (with obstacles) and the layout it was written from."""
    layout = generate_layout(2, "t_junction")
    path = write_stage(layout, tmp_path_factory.mktemp("good") / "good.usda")
    return path, layout


def _box(layout: HallwayLayout, i: int) -> str:
    return f"/World/Hallway/{layout.box_kinds[i]}_{i:02d}"


def _set_nav(name, value):
    return lambda s: s.GetPrimAtPath(NAV).GetAttribute(f"warpcrowd:{name}").Set(value)


def _edit_array(name, index, value, vt):
    def edit(s):
        attr = s.GetPrimAtPath(NAV).GetAttribute(f"warpcrowd:{name}")
        v = list(attr.Get())
        v[index] = value
        attr.Set(vt(v))
    return edit


def _nested(layout):
    def edit(s):
        src = _box(layout, 2)
        UsdGeom.Xform.Define(s, "/World/Hallway/group")
        Sdf.CopySpec(s.GetRootLayer(), src, s.GetRootLayer(), "/World/Hallway/group/" + src.rsplit("/", 1)[1])
        s.RemovePrim(src)
    return edit


def _renamed_kind(layout):
    def edit(s):
        src = _box(layout, 1)
        dst = f"/World/Hallway/pillar_{1:02d}" if layout.box_kinds[1] != "pillar" else "/World/Hallway/wall_01"
        Sdf.CopySpec(s.GetRootLayer(), src, s.GetRootLayer(), dst)
        s.RemovePrim(src)
    return edit


def _cases(layout):
    b2, last = _box(layout, 2), _box(layout, len(layout.boxes) - 1)
    return {
        # (edit, substrings the message must hold)
        "removed_box": (lambda s: s.RemovePrim(b2), ["/World/Hallway", "02", "gap"]),
        "removed_last_box": (lambda s: s.RemovePrim(last), ["warpcrowd:boxCount", str(len(layout.boxes))]),
        "inactive_box": (lambda s: s.GetPrimAtPath(b2).SetActive(False), [b2, "inactive"]),
        "box_as_mesh": (lambda s: s.GetPrimAtPath(b2).SetTypeName("Mesh"), [b2, "Mesh", "Cube"]),
        "box_nested_in_xform": (_nested(layout), ["/World/Hallway/group"]),
        "box_with_child": (lambda s: UsdGeom.Cube.Define(s, b2 + "/extra"), [b2 + "/extra"]),
        "extra_world_prim": (lambda s: UsdGeom.Cube.Define(s, "/World/wall_99"), ["/World/wall_99"]),
        "kind_differs_from_name": (_renamed_kind(layout), ["warpcrowd:kind", "_01"]),
        "hallway_offset": (lambda s: UsdGeom.Xformable(s.GetPrimAtPath("/World/Hallway")).AddTranslateOp()
                           .Set(Gf.Vec3d(5, 0, 0)), ["/World/Hallway", "transform"]),
        "animated_translate": (lambda s: UsdGeom.Xformable(s.GetPrimAtPath(b2)).GetOrderedXformOps()[0]
                               .GetAttr().Set(Gf.Vec3d(0, 0, 1.25), 1.0), [b2, "xformOp:translate", "time samples"]),
        "nan_box_size": (lambda s: UsdGeom.Cube(s.GetPrimAtPath(b2)).GetSizeAttr().Set(NAN), [b2, "size"]),
        "nan_box_translate": (lambda s: UsdGeom.Xformable(s.GetPrimAtPath(b2)).GetOrderedXformOps()[0]
                              .Set(Gf.Vec3d(NAN, 0, 1.25)), [b2, "finite"]),
        "nan_stream": (_edit_array("streamAxes", 0, Gf.Vec2f(NAN, NAN), Vt.Vec2fArray),
                       [NAV, "warpcrowd:streamAxes", "finite"]),
        "inf_stream": (_edit_array("streamAxes", 1, Gf.Vec2f(float("inf"), 0), Vt.Vec2fArray),
                       [NAV, "warpcrowd:streamAxes", "finite"]),
        "far_stream": (_edit_array("streamAxes", 1, Gf.Vec2f(1e30, 0), Vt.Vec2fArray),
                       [NAV, "warpcrowd:streamAxes", "grid"]),
        "zero_length_stream": (_set_nav("streamAxes", Vt.Vec2fArray([Gf.Vec2f(0, 0), Gf.Vec2f(0, 0)])),
                               [NAV, "warpcrowd:streamAxes", "length"]),
        "nan_width": (_edit_array("corridorWidths", 0, NAN, Vt.FloatArray),
                      [NAV, "warpcrowd:corridorWidths", "finite"]),
        "zero_width": (_edit_array("corridorWidths", 0, 0.0, Vt.FloatArray), [NAV, "warpcrowd:corridorWidths", "> 0"]),
        "nan_route": (_edit_array("routePoints", 0, Gf.Vec2f(NAN, 0), Vt.Vec2fArray),
                      [NAV, "warpcrowd:routePoints", "finite"]),
        "nan_origin": (_set_nav("gridOrigin", Gf.Vec2d(NAN, 0)), [NAV, "warpcrowd:gridOrigin", "finite"]),
        "nan_resolution": (_set_nav("resolution", NAN), [NAV, "warpcrowd:resolution"]),
        "inf_free_area": (_set_nav("freeArea", float("inf")), [NAV, "warpcrowd:freeArea", "finite"]),
        "wrong_type_origin": (lambda s: (s.GetPrimAtPath(NAV).RemoveProperty("warpcrowd:gridOrigin"),
                                         s.GetPrimAtPath(NAV).CreateAttribute("warpcrowd:gridOrigin",
                                                                              Sdf.ValueTypeNames.String).Set("0 0")),
                              [NAV, "warpcrowd:gridOrigin", "double2"]),
        "animated_resolution": (lambda s: s.GetPrimAtPath(NAV).GetAttribute("warpcrowd:resolution")
                                .Set(0.1, 1.0), [NAV, "warpcrowd:resolution", "time samples"]),
        "inactive_navgrid": (lambda s: s.GetPrimAtPath(NAV).SetActive(False), [NAV, "inactive"]),
    }


CASES = sorted(_cases(generate_layout(2, "t_junction")))


@pytest.mark.parametrize("case", CASES)
def test_bad_stage_is_refused_naming_what_is_wrong(good, tmp_path, case):
    src, layout = good
    edit, needles = _cases(layout)[case]
    path = edited_stage(src, tmp_path / f"{case}.usda", edit)
    with pytest.raises(StageError) as info:
        read_stage(path)
    msg = str(info.value)
    assert str(path) in msg
    for needle in needles:
        assert needle in msg, (case, needle, msg)


def test_good_stage_still_reads_and_boxes_follow_their_numbers(good, tmp_path):
    src, layout = good
    back = read_stage(src)
    np.testing.assert_allclose(back.boxes, layout.boxes, atol=1e-5)
    assert back.box_kinds == layout.box_kinds
    # child order is not the box order: the number in the name is
    path = edited_stage(src, tmp_path / "reordered.usda", lambda s: s.GetPrimAtPath("/World/Hallway").SetChildrenReorder(
        [p.GetName() for p in reversed(s.GetPrimAtPath("/World/Hallway").GetChildren())]))
    again = read_stage(path)
    np.testing.assert_allclose(again.boxes, layout.boxes, atol=1e-5)
    assert again.box_kinds == layout.box_kinds


def test_invisible_box_still_collides(good, tmp_path):
    """Visibility is display-only (documented): an invisible box is still read, so grid and physics agree."""
    src, layout = good
    path = edited_stage(src, tmp_path / "invisible.usda",
                    lambda s: UsdGeom.Imageable(s.GetPrimAtPath(_box(layout, 2))).MakeInvisible())
    assert len(read_stage(path).boxes) == len(layout.boxes)


def test_stage_without_box_count_is_still_read(good, tmp_path):
    """Stages written before warpcrowd:boxCount existed are read (gaps are still refused)."""
    src, layout = good
    path = edited_stage(src, tmp_path / "old.usda",
                    lambda s: s.GetPrimAtPath("/World/Hallway").RemoveProperty("warpcrowd:boxCount"))
    assert len(read_stage(path).boxes) == len(layout.boxes)


def test_validate_refuses_non_finite_streams_and_widths():
    for field, value in (("stream_axes", NAN), ("corridor_widths_m", NAN)):
        layout = generate_layout(1, "straight")
        arr = getattr(layout, field).copy()
        arr.flat[0] = value
        setattr(layout, field, arr)
        with pytest.raises(ValueError, match=field):
            layout.validate()


def test_cache_refuses_a_bad_cached_layout(good, tmp_path):
    """The pxr-free cache validates what it returns (a cache made by the older, laxer reader may hold NaN)."""
    from scenes_usd.cache import cache_path, read_cache, write_cache
    src, layout = good
    stage = tmp_path / "h.usda"
    stage.write_bytes(src.read_bytes())
    bad = read_stage(stage)
    bad.stream_axes = bad.stream_axes.copy()
    bad.stream_axes[0, 0] = np.nan
    write_cache(stage, bad)
    assert Path(cache_path(stage)).exists()
    with pytest.raises(StageError, match="stream_axes"):
        read_cache(stage)
