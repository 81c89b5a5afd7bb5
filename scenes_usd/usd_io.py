"""Author a HallwayLayout as a USD stage (usd-core) and read it back; the stage is the scene's source of truth.

Stage layout (upAxis Z, metersPerUnit 1, defaultPrim /World, ``warpcrowd:schemaVersion = 1`` on /World)::

    /World                      Xform
    /World/physicsScene         UsdPhysics.Scene, gravity -Z 9.81 m/s^2
    /World/Hallway              Xform, warpcrowd:boxCount = number of box prims
    /World/Hallway/floor        Cube (thin slab below z = 0), CollisionAPI, warpcrowd:kind = "floor"
    /World/Hallway/wall_00 ...  Cube size 1, xformOps translate (cx, cy, h/2), rotateZ (deg), scale
                                (2 hx, 2 hy, h), CollisionAPI, warpcrowd:kind in wall/pillar/bench/recess
    /World/Hallway/NavGrid      Scope with the occupancy grid, routes, stream axes (attributes below)

Box prims are named ``{kind}_{row:02d}`` and read back in the order of ``row`` (not child order). The stage
is written with ``Sdf.Layer.Export`` of an in-memory root layer: no timestamps, so the same layout gives
the same bytes.

What the reader accepts (anything else is a :class:`StageError` naming the prim or attribute): exactly the
tree above, every prim a ``def`` of the listed type and active; no other defined prim under /World or at
the root (``class``/``over``-only root prims are ignored); no children below the boxes, floor and NavGrid;
box rows counting up from 0 without gaps, ``warpcrowd:kind`` equal to the name's kind and, when
``warpcrowd:boxCount`` is authored (stages written before it existed lack it), that many boxes; /World and
/World/Hallway untransformed; every attribute read of its written type, static (no time samples) and
finite, with resolution > 0, widths in (0, grid size], stream axes of non-zero length inside the grid.
Visibility and purpose are display-only and deliberately ignored: an invisible box still collides and
still blocks the grid, so the grid and the physics always hold the same boxes.
"""

from __future__ import annotations

import math
import os
import re
from pathlib import Path

import numpy as np

from scenes_usd.layout import BOX_KINDS, KINDS, HallwayLayout

SCHEMA_VERSION = 1
FLOOR_THICKNESS_M = 0.1
_COLORS = {"wall": (0.75, 0.75, 0.72), "recess": (0.6, 0.65, 0.8), "pillar": (0.7, 0.45, 0.35),
           "bench": (0.35, 0.55, 0.35), "floor": (0.4, 0.4, 0.42)}


class StageError(ValueError):
    """A hallway stage that cannot be read; the message names the file and what is wrong."""


def _pxr():
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdPhysics, Vt
    return Gf, Sdf, Usd, UsdGeom, UsdPhysics, Vt


def write_stage(layout: HallwayLayout, path: str | os.PathLike) -> Path:
    """Write ``layout`` to ``path`` (.usda text or .usd/.usdc binary by extension); returns the path."""
    Gf, Sdf, Usd, UsdGeom, UsdPhysics, Vt = _pxr()
    layout.validate()
    path = Path(path)
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    _attr(world.GetPrim(), "schemaVersion", Sdf.ValueTypeNames.Int, SCHEMA_VERSION)
    scene = UsdPhysics.Scene.Define(stage, "/World/physicsScene")
    scene.CreateGravityDirectionAttr(Gf.Vec3f(0.0, 0.0, -1.0))
    scene.CreateGravityMagnitudeAttr(9.81)
    hall = UsdGeom.Xform.Define(stage, "/World/Hallway").GetPrim()
    _attr(hall, "boxCount", Sdf.ValueTypeNames.Int, len(layout.boxes))

    h, w = layout.occupancy.shape
    res = layout.resolution_m
    ox, oy = (float(v) for v in layout.grid_origin_xy)
    _cube(stage, "/World/Hallway/floor", "floor", (ox + w * res / 2, oy + h * res / 2, -FLOOR_THICKNESS_M / 2),
          0.0, (w * res, h * res, FLOOR_THICKNESS_M))
    for i, (box, kind) in enumerate(zip(layout.boxes.astype(np.float64), layout.box_kinds)):
        cx, cy, hx, hy, yaw, height = (float(v) for v in box)
        _cube(stage, f"/World/Hallway/{kind}_{i:02d}", kind, (cx, cy, height / 2), math.degrees(yaw),
              (2 * hx, 2 * hy, height))

    nav = UsdGeom.Scope.Define(stage, "/World/Hallway/NavGrid").GetPrim()
    T = Sdf.ValueTypeNames
    _attr(nav, "name", T.String, layout.name)
    _attr(nav, "kind", T.String, layout.kind)
    _attr(nav, "seed", T.Int, int(layout.seed))
    _attr(nav, "occupancy", T.IntArray, Vt.IntArray.FromNumpy(layout.occupancy.ravel().astype(np.int32)))
    _attr(nav, "occupancyShape", T.Int2, Gf.Vec2i(h, w))
    _attr(nav, "gridOrigin", T.Double2, Gf.Vec2d(ox, oy))
    _attr(nav, "resolution", T.Double, float(res))
    pts = np.concatenate(layout.routes).astype(np.float32)
    _attr(nav, "routePoints", T.Float2Array, Vt.Vec2fArray.FromNumpy(pts))
    _attr(nav, "routeCounts", T.IntArray, Vt.IntArray([len(r) for r in layout.routes]))
    _attr(nav, "streamAxes", T.Float2Array,
          Vt.Vec2fArray.FromNumpy(np.asarray(layout.stream_axes, np.float32).reshape(-1, 2)))
    _attr(nav, "corridorWidths", T.FloatArray, Vt.FloatArray.FromNumpy(layout.corridor_widths_m.astype(np.float32)))
    _attr(nav, "freeArea", T.Double, float(layout.free_area_m2))
    path.parent.mkdir(parents=True, exist_ok=True)
    if not stage.GetRootLayer().Export(str(path)):
        raise OSError(f"could not write USD stage {path}")
    return path


def _attr(prim, name, type_name, value):
    prim.CreateAttribute(f"warpcrowd:{name}", type_name, custom=True).Set(value)


def _cube(stage, prim_path, kind, translate, yaw_deg, scale):
    Gf, Sdf, Usd, UsdGeom, UsdPhysics, Vt = _pxr()
    cube = UsdGeom.Cube.Define(stage, prim_path)
    cube.CreateSizeAttr(1.0)
    cube.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(-0.5), Gf.Vec3f(0.5)]))
    cube.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Vec3d(*translate))
    cube.AddRotateZOp(UsdGeom.XformOp.PrecisionDouble).Set(float(yaw_deg))
    cube.AddScaleOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Vec3d(*scale))
    cube.CreateDisplayColorAttr(Vt.Vec3fArray([Gf.Vec3f(*_COLORS[kind])]))
    UsdPhysics.CollisionAPI.Apply(cube.GetPrim())
    _attr(cube.GetPrim(), "kind", Sdf.ValueTypeNames.String, kind)


# --------------------------------------------------------------------------------------------- reading
_BOX_NAME = re.compile(r"^(%s)_(\d+)$" % "|".join(BOX_KINDS))


def read_stage(path: str | os.PathLike) -> HallwayLayout:
    """Read a hallway stage written by :func:`write_stage`; raise :class:`StageError` on bad input."""
    Gf, Sdf, Usd, UsdGeom, UsdPhysics, Vt = _pxr()
    from pxr import Tf

    path = Path(path)
    T = Sdf.ValueTypeNames

    def fail(msg):
        raise StageError(f"{path}: {msg}")

    if not path.exists():
        fail("file does not exist")
    if not path.is_file():
        fail("is not a file")
    try:
        cached = Sdf.Layer.Find(str(path))
        if cached:                       # a layer of this path is still open in this process: re-read it
            cached.Reload(force=True)
        stage = Usd.Stage.Open(str(path))
    except Tf.ErrorException as e:
        fail(f"not a readable USD file (corrupt or truncated?): {_first_line(e)}")
    if stage is None:
        fail("not a readable USD file (Usd.Stage.Open returned None)")
    up = UsdGeom.GetStageUpAxis(stage)
    if up != UsdGeom.Tokens.z:
        fail(f"upAxis is {up!r}, expected 'Z'")
    mpu = UsdGeom.GetStageMetersPerUnit(stage)
    if mpu != 1.0:
        fail(f"metersPerUnit is {mpu}, expected 1.0")

    def need(prim_path, type_name):
        prim = stage.GetPrimAtPath(prim_path)
        if not prim.IsValid():
            fail(f"missing prim {prim_path}")
        _check_prim(prim, type_name, fail)
        return prim

    world = need("/World", "Xform")
    version = _get(world, "schemaVersion", fail, T.Int, required=False)
    if version != SCHEMA_VERSION:
        fail(f"warpcrowd:schemaVersion on /World is {version!r}, expected {SCHEMA_VERSION}")
    hall = need("/World/Hallway", "Xform")
    nav = need("/World/Hallway/NavGrid", "Scope")
    for prim in (world, hall):           # boxes are read in their local frame: nothing may move it
        _check_identity_xform(prim, fail)

    # every prim the simulation could miss is an error: only the documented tree is read
    for prim in stage.GetPseudoRoot().GetAllChildren():
        if prim.GetPath() != world.GetPath() and prim.IsDefined() and not prim.IsAbstract():
            fail(f"unexpected prim {prim.GetPath()} ({prim.GetTypeName() or 'no type'}): only /World is read")
    for prim in world.GetAllChildren():
        if prim.GetName() == "Hallway":
            continue
        if prim.GetName() == "physicsScene":
            _check_prim(prim, "PhysicsScene", fail)
            _no_children(prim, fail)
            continue
        fail(f"unexpected prim {prim.GetPath()} ({prim.GetTypeName() or 'no type'}): /World holds only "
             f"physicsScene and Hallway")
    _no_children(nav, fail)

    found = {}                            # box index -> (prim, kind)
    for prim in hall.GetAllChildren():
        name = prim.GetName()
        if name == "NavGrid":
            continue
        if name == "floor":
            _check_prim(prim, "Cube", fail)
            _no_children(prim, fail)
            if _get(prim, "kind", fail, T.String) != "floor":
                fail(f"{prim.GetPath()}: warpcrowd:kind must be 'floor'")
            continue
        m = _BOX_NAME.match(name)
        if not m:
            fail(f"unexpected prim {prim.GetPath()} ({prim.GetTypeName() or 'no type'}): /World/Hallway holds "
                 f"only floor, NavGrid and Cube box prims named <kind>_<index> with kind in {BOX_KINDS}")
        _check_prim(prim, "Cube", fail)
        _no_children(prim, fail)
        index = int(m.group(2))
        if name != f"{m.group(1)}_{index:02d}":
            fail(f"{prim.GetPath()}: box prim name must be {m.group(1)}_{index:02d}")
        if index in found:
            fail(f"{prim.GetPath()} and {found[index][0].GetPath()} have the same box index {index}")
        kind = _get(prim, "kind", fail, T.String)
        if kind not in BOX_KINDS:
            fail(f"{prim.GetPath()}: warpcrowd:kind {kind!r} is unknown; allowed {BOX_KINDS}")
        if kind != m.group(1):
            fail(f"{prim.GetPath()}: warpcrowd:kind is {kind!r} but the prim name says {m.group(1)!r}")
        found[index] = (prim, kind)
    missing = sorted(set(range(max(found, default=-1) + 1)) - set(found))
    if missing:
        fail(f"box prims under /World/Hallway must be numbered 0..{len(found) + len(missing) - 1} without gaps; "
             f"no box prim numbered {', '.join(f'{i:02d}' for i in missing[:10])} (removed?)")
    count = _get(hall, "boxCount", fail, T.Int, required=False)   # absent in stages written before it existed
    if count is not None and count != len(found):
        fail(f"/World/Hallway: warpcrowd:boxCount is {count} but the stage has {len(found)} box prims "
             f"(a box prim was removed or added)")
    boxes, kinds = [], []
    for index in range(len(found)):
        prim, kind = found[index]
        boxes.append(_box_from_cube(UsdGeom.Cube(prim), lambda msg, p=prim: fail(f"{p.GetPath()}: {msg}")))
        kinds.append(kind)

    def nav_get(name, type_name, **kw):
        return _get(nav, name, fail, type_name, **kw)

    def nav_fail(name, msg):
        fail(f"{nav.GetPath()}: warpcrowd:{name} {msg}")

    def finite(name, values):
        v = np.asarray(values, dtype=np.float64)
        if v.size == 0:
            return v
        rows = v.reshape(len(v), -1) if v.ndim else v.reshape(1, 1)
        bad = np.flatnonzero(~np.isfinite(rows).all(axis=1))
        if len(bad):
            what = f"entry {int(bad[0])} is {rows[bad[0]].tolist()}" if v.ndim else f"it is {float(v)}"
            nav_fail(name, f"must be finite (no NaN or inf); {what}")
        return v

    shape = tuple(nav_get("occupancyShape", T.Int2))
    occ = np.asarray(nav_get("occupancy", T.IntArray), dtype=np.int64)
    if len(shape) != 2 or min(shape) < 1 or occ.size != shape[0] * shape[1]:
        fail(f"warpcrowd:occupancy has {occ.size} values, warpcrowd:occupancyShape is {shape}")
    if ((occ != 0) & (occ != 1)).any():
        fail("warpcrowd:occupancy values must be 0 or 1")
    origin = finite("gridOrigin", np.asarray(nav_get("gridOrigin", T.Double2), dtype=np.float64)[None])[0]
    res = float(finite("resolution", nav_get("resolution", T.Double)))
    if res <= 0:
        nav_fail("resolution", f"is {res}, must be > 0")
    extent = np.array([shape[1], shape[0]], np.float64) * res          # grid size in x, y [m]
    pts = finite("routePoints", np.asarray(nav_get("routePoints", T.Float2Array), dtype=np.float64).reshape(-1, 2))
    pts = pts.astype(np.float32)
    counts = np.asarray(nav_get("routeCounts", T.IntArray), dtype=np.int64)
    if len(counts) < 1 or (counts < 2).any() or counts.sum() != len(pts):
        fail(f"warpcrowd:routeCounts {counts.tolist()} does not split {len(pts)} route points into routes of >= 2")
    routes = np.split(pts, np.cumsum(counts)[:-1])
    axes = np.asarray(nav_get("streamAxes", T.Float2Array), dtype=np.float64).reshape(-1, 2)
    if len(axes) < 2 or len(axes) % 2:
        nav_fail("streamAxes", f"must hold one or more (start, end) pairs, got {len(axes)} points")
    axes = finite("streamAxes", axes)
    outside = np.flatnonzero(((axes < origin) | (axes > origin + extent)).any(axis=1))
    if len(outside):
        nav_fail("streamAxes", f"point {int(outside[0])} {axes[outside[0]].tolist()} is outside the grid "
                               f"x in [{origin[0]:.3f}, {origin[0] + extent[0]:.3f}], "
                               f"y in [{origin[1]:.3f}, {origin[1] + extent[1]:.3f}] m")
    axes = axes.reshape(-1, 2, 2)
    short = np.flatnonzero(np.linalg.norm(axes[:, 1] - axes[:, 0], axis=1) <= 1e-6)
    if len(short):
        nav_fail("streamAxes", f"axis {int(short[0])} has zero length (start == end)")
    widths = finite("corridorWidths", nav_get("corridorWidths", T.FloatArray))
    if widths.ndim != 1 or len(widths) < 1:
        nav_fail("corridorWidths", "must hold at least one width")
    if (widths <= 0).any() or (widths > extent.max()).any():
        nav_fail("corridorWidths", f"values {widths.tolist()} must be > 0 and <= {extent.max():.3f} m "
                                   f"(the grid's size)")
    free_area = float(finite("freeArea", nav_get("freeArea", T.Double)))
    kind = nav_get("kind", T.String)
    if kind not in KINDS:
        fail(f"warpcrowd:kind {kind!r} is unknown; allowed {KINDS}")
    layout = HallwayLayout(
        name=nav_get("name", T.String), kind=kind,
        boxes=np.asarray(boxes, dtype=np.float32).reshape(-1, 6), box_kinds=kinds,
        occupancy=occ.reshape(shape).astype(np.uint8), grid_origin_xy=origin, routes=list(routes),
        stream_axes=axes.astype(np.float32), corridor_widths_m=widths.astype(np.float32),
        free_area_m2=free_area, resolution_m=res,
        seed=int(nav_get("seed", T.Int, required=False, default=-1)))
    try:
        layout.validate()
    except ValueError as e:
        fail(str(e))
    return layout


def _first_line(e: Exception) -> str:
    """The human part of a ``Tf.ErrorException`` ("Error in 'f' at line N in file F : 'message'" ...)."""
    text = " ".join(str(e).split())
    parts = [p.split(" : ", 1)[1].strip("' ") for p in text.split("Error in '") if " : " in p]
    return ("; ".join(parts) or text)[:400]


def _check_prim(prim, type_name, fail) -> None:
    """``prim`` is a defined (``def``), active, concrete prim of schema type ``type_name``."""
    if not prim.IsDefined() or prim.IsAbstract():
        fail(f"{prim.GetPath()} is not a defined prim (an 'over' or 'class' spec only)")
    if not prim.IsActive():
        fail(f"{prim.GetPath()} is inactive (active = false); deactivated prims are not supported "
             f"(a box must be present in both the grid and the physics, or removed from both)")
    if prim.GetTypeName() != type_name:
        fail(f"{prim.GetPath()} is a {prim.GetTypeName() or 'typeless prim'}, expected {type_name}")


def _no_children(prim, fail) -> None:
    for child in prim.GetAllChildren():
        fail(f"unexpected prim {child.GetPath()} ({child.GetTypeName() or 'no type'}): {prim.GetPath()} "
             f"must have no children (nested geometry is not read)")


def _check_static(attr, fail) -> None:
    if attr.GetNumTimeSamples() > 0:
        fail(f"{attr.GetPath()} has time samples; only a static (default) value is supported")


def _check_identity_xform(prim, fail) -> None:
    from pxr import UsdGeom
    xf = UsdGeom.Xformable(prim)
    for op in xf.GetOrderedXformOps():
        _check_static(op.GetAttr(), fail)
    m = np.array(xf.GetLocalTransformation(), dtype=np.float64)
    if not np.array_equal(m, np.eye(4)):
        fail(f"{prim.GetPath()} has a non-identity transform (xformOps {list(xf.GetXformOpOrderAttr().Get() or [])}); "
             f"hallway boxes are read in the /World frame, so /World and /World/Hallway must not be moved")


def _get(prim, name, fail, type_name, required=True, default=None):
    """Static value of ``warpcrowd:{name}`` of type ``type_name`` (an ``Sdf.ValueTypeName``)."""
    attr = prim.GetAttribute(f"warpcrowd:{name}")
    if not attr.IsValid() or not attr.HasAuthoredValue():
        if required:
            fail(f"{prim.GetPath()} has no attribute warpcrowd:{name}")
        return default
    _check_static(attr, fail)
    if attr.GetTypeName().type != type_name.type:
        fail(f"{attr.GetPath()} is of type {attr.GetTypeName()}, expected {type_name}")
    value = attr.Get()
    if value is None:
        fail(f"{attr.GetPath()} has no value")
    return value


def _box_from_cube(cube, fail) -> list[float]:
    """``[cx, cy, hx, hy, yaw, height]`` of a Cube prim from its local transform (row-vector matrix)."""
    size_attr = cube.GetSizeAttr()
    _check_static(size_attr, fail)
    for op in cube.GetOrderedXformOps():
        _check_static(op.GetAttr(), fail)
    size = float(size_attr.Get())
    if not (math.isfinite(size) and size > 0):
        fail(f"size is {size}, must be finite and > 0")
    m = np.array(cube.GetLocalTransformation(), dtype=np.float64)   # rows: scaled local axes, translation
    if not np.isfinite(m).all():
        fail(f"transform (xformOps {list(cube.GetXformOpOrderAttr().Get() or [])}) is not finite (NaN or inf)")
    ax, ay, az = m[0, :3] * size, m[1, :3] * size, m[2, :3] * size
    sx, sy, sz = np.linalg.norm(ax), np.linalg.norm(ay), np.linalg.norm(az)
    if min(sx, sy, sz) <= 0:
        fail("degenerate (zero) scale")
    if abs(ax[2]) > 1e-6 * sx or abs(ay[2]) > 1e-6 * sy or abs(az[0]) + abs(az[1]) > 1e-6 * sz or az[2] <= 0:
        fail("box is tilted: only rotations about z are supported")
    if abs(np.dot(ax, ay)) > 1e-6 * sx * sy:
        fail("box is sheared")
    tz = m[3, 2]
    if abs(tz - sz / 2) > 1e-5:
        fail(f"box does not stand on the floor (bottom at z={tz - sz / 2:.6f} m)")
    yaw = math.atan2(ax[1], ax[0])
    return [m[3, 0], m[3, 1], sx / 2, sy / 2, yaw, sz]


def load_layouts(paths) -> list[HallwayLayout]:
    """Read several stages (in the given order); raises :class:`StageError` on the first bad one."""
    return [read_stage(p) for p in paths]
