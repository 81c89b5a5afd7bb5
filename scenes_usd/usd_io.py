"""Author a HallwayLayout as a USD stage (usd-core) and read it back; the stage is the scene's source of truth.

Stage layout (upAxis Z, metersPerUnit 1, defaultPrim /World, ``warpcrowd:schemaVersion = 1`` on /World)::

    /World                      Xform
    /World/physicsScene         UsdPhysics.Scene, gravity -Z 9.81 m/s^2
    /World/Hallway              Xform
    /World/Hallway/floor        Cube (thin slab below z = 0), CollisionAPI, warpcrowd:kind = "floor"
    /World/Hallway/wall_00 ...  Cube size 1, xformOps translate (cx, cy, h/2), rotateZ (deg), scale
                                (2 hx, 2 hy, h), CollisionAPI, warpcrowd:kind in wall/pillar/bench/recess
    /World/Hallway/NavGrid      Scope with the occupancy grid, routes, stream axes (attributes below)

Box prims are named ``{kind}_{row:02d}`` and read back in child order. The stage is written with
``Sdf.Layer.Export`` of an in-memory root layer: no timestamps, so the same layout gives the same bytes.
"""

from __future__ import annotations

import math
import os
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
    UsdGeom.Xform.Define(stage, "/World/Hallway")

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
def read_stage(path: str | os.PathLike) -> HallwayLayout:
    """Read a hallway stage written by :func:`write_stage`; raise :class:`StageError` on bad input."""
    Gf, Sdf, Usd, UsdGeom, UsdPhysics, Vt = _pxr()
    from pxr import Tf

    path = Path(path)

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
    world = stage.GetPrimAtPath("/World")
    if not world.IsValid():
        fail("missing prim /World")
    version = _get(world, "schemaVersion", fail, required=False)
    if version != SCHEMA_VERSION:
        fail(f"warpcrowd:schemaVersion on /World is {version!r}, expected {SCHEMA_VERSION}")
    hall = stage.GetPrimAtPath("/World/Hallway")
    if not hall.IsValid():
        fail("missing prim /World/Hallway")
    nav = stage.GetPrimAtPath("/World/Hallway/NavGrid")
    if not nav.IsValid():
        fail("missing prim /World/Hallway/NavGrid")

    boxes, kinds = [], []
    for prim in hall.GetChildren():
        if not prim.IsA(UsdGeom.Cube) or prim.GetName() == "floor":
            continue
        kind = _get(prim, "kind", fail)
        if kind not in BOX_KINDS:
            fail(f"{prim.GetPath()}: warpcrowd:kind {kind!r} is unknown; allowed {BOX_KINDS}")
        boxes.append(_box_from_cube(UsdGeom.Cube(prim), lambda m, p=prim: fail(f"{p.GetPath()}: {m}")))
        kinds.append(kind)

    shape = tuple(_get(nav, "occupancyShape", fail))
    occ = np.asarray(_get(nav, "occupancy", fail), dtype=np.int64)
    if len(shape) != 2 or min(shape) < 1 or occ.size != shape[0] * shape[1]:
        fail(f"warpcrowd:occupancy has {occ.size} values, warpcrowd:occupancyShape is {shape}")
    if ((occ != 0) & (occ != 1)).any():
        fail("warpcrowd:occupancy values must be 0 or 1")
    origin = np.asarray(_get(nav, "gridOrigin", fail), dtype=np.float64)
    if origin.shape != (2,):
        fail(f"warpcrowd:gridOrigin must have 2 values, got shape {origin.shape}")
    pts = np.asarray(_get(nav, "routePoints", fail), dtype=np.float32).reshape(-1, 2)
    counts = np.asarray(_get(nav, "routeCounts", fail), dtype=np.int64)
    if len(counts) < 1 or (counts < 2).any() or counts.sum() != len(pts):
        fail(f"warpcrowd:routeCounts {counts.tolist()} does not split {len(pts)} route points into routes of >= 2")
    routes = np.split(pts, np.cumsum(counts)[:-1])
    axes = np.asarray(_get(nav, "streamAxes", fail), dtype=np.float32)
    if axes.size % 4:
        fail(f"warpcrowd:streamAxes must hold (start, end) pairs, got {len(axes)} points")
    kind = _get(nav, "kind", fail)
    if kind not in KINDS:
        fail(f"warpcrowd:kind {kind!r} is unknown; allowed {KINDS}")
    layout = HallwayLayout(
        name=_get(nav, "name", fail), kind=kind,
        boxes=np.asarray(boxes, dtype=np.float32).reshape(-1, 6), box_kinds=kinds,
        occupancy=occ.reshape(shape).astype(np.uint8), grid_origin_xy=origin, routes=list(routes),
        stream_axes=axes.reshape(-1, 2, 2), corridor_widths_m=np.asarray(_get(nav, "corridorWidths", fail),
                                                                          dtype=np.float32),
        free_area_m2=float(_get(nav, "freeArea", fail)), resolution_m=float(_get(nav, "resolution", fail)),
        seed=int(_get(nav, "seed", fail, required=False, default=-1)))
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


def _get(prim, name, fail, required=True, default=None):
    attr = prim.GetAttribute(f"warpcrowd:{name}")
    if not attr.IsValid() or not attr.HasAuthoredValue():
        if required:
            fail(f"{prim.GetPath()} has no attribute warpcrowd:{name}")
        return default
    return attr.Get()


def _box_from_cube(cube, fail) -> list[float]:
    """``[cx, cy, hx, hy, yaw, height]`` of a Cube prim from its local transform (row-vector matrix)."""
    m = np.array(cube.GetLocalTransformation(), dtype=np.float64)   # rows: scaled local axes, translation
    size = float(cube.GetSizeAttr().Get())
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
