"""A checked cache of hallways read from USD, for machines without usd-core (e.g. a locked-down GPU box).

The stage stays the source of truth: ``hallway_000.usda.layout.npz`` beside ``hallway_000.usda`` holds what
``read_stage`` returned together with the SHA-256 of the stage file, and is used only when pxr cannot be
imported and the stage's hash still matches. Any edit to the stage invalidates its cache entry.
"""

from __future__ import annotations

import hashlib
import os

import numpy as np

from scenes_usd.layout import HallwayLayout


def stage_sha256(path) -> str:
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def cache_path(stage_path) -> str:
    return os.fspath(stage_path) + ".layout.npz"


def write_cache(stage_path, layout: HallwayLayout) -> None:
    data = {"sha256": np.array(stage_sha256(stage_path)), "name": np.array(layout.name), "kind": np.array(layout.kind),
            "boxes": layout.boxes, "box_kinds": np.array(list(layout.box_kinds), dtype=str),
            "occupancy": layout.occupancy, "grid_origin_xy": layout.grid_origin_xy,
            "num_routes": np.array(len(layout.routes)), "stream_axes": layout.stream_axes,
            "corridor_widths_m": layout.corridor_widths_m, "free_area_m2": np.array(layout.free_area_m2),
            "resolution_m": np.array(layout.resolution_m), "seed": np.array(layout.seed)}
    for i, r in enumerate(layout.routes):
        data[f"route_{i}"] = r
    tmp = f"{cache_path(stage_path)}.{os.getpid()}.tmp.npz"   # per process: concurrent runs share the folder
    np.savez(tmp, **data)
    os.replace(tmp, cache_path(stage_path))


def read_cache(stage_path) -> HallwayLayout | None:
    """The cached layout of ``stage_path`` if present and made from this exact file, else None."""
    p = cache_path(stage_path)
    if not os.path.exists(p):
        return None
    with np.load(p, allow_pickle=False) as z:
        if str(z["sha256"]) != stage_sha256(stage_path):
            return None
        layout = HallwayLayout(
            name=str(z["name"]), kind=str(z["kind"]), boxes=z["boxes"], box_kinds=[str(k) for k in z["box_kinds"]],
            occupancy=z["occupancy"], grid_origin_xy=z["grid_origin_xy"],
            routes=[z[f"route_{i}"] for i in range(int(z["num_routes"]))], stream_axes=z["stream_axes"],
            corridor_widths_m=z["corridor_widths_m"], free_area_m2=float(z["free_area_m2"]),
            resolution_m=float(z["resolution_m"]), seed=int(z["seed"]))
    try:                                  # a cache written by an older, laxer reader may hold a bad layout
        layout.validate()
    except ValueError as e:
        from scenes_usd.usd_io import StageError
        raise StageError(f"{p}: cached layout is invalid (delete the cache or fix the stage): {e}") from None
    return layout


def load_layouts_cached(paths, reader):
    """``reader(paths)`` (pxr) when usd-core is importable, refreshing the cache; else the checked cache."""
    try:
        import pxr  # noqa: F401
    except ImportError:
        out = [read_cache(p) for p in paths]
        missing = [os.fspath(p) for p, lay in zip(paths, out) if lay is None]
        if missing:
            raise ImportError(f"usd-core (pxr) is not installed and no valid cache exists for {missing[:3]}; "
                              f"pip install 'usd-core<26.9'") from None
        return out
    layouts = reader(paths)
    for p, lay in zip(paths, layouts):
        write_cache(p, lay)
    return layouts
