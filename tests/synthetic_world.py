"""A small hand-made World for the scene / vehicle / camera / simulation tests (no procedural generator
needed).

Terrain: gentle hills (a few metres) plus a known slope; route: an S-curve of about `length_m`; a handful of
trees, bushes and rocks kept clear of the route. If `sim.world.appearance` is not importable yet, a plain
fallback appearance (trail brown / grass green with texture noise, IR grey) is registered for the tests only.
"""

from __future__ import annotations

import sys
import types

import numpy as np

from sim.scenario import Scenario, Season, TimeOfDay, load_scenario
from sim.world.model import ObjectKind, Objects, Trail, TrailKind, World
from simimap.geo import GeoFrame, MapCanvas
from simimap.types import Modality


def make_world(
    length_m: float = 120.0,
    relief_m: float = 2.0,
    n_objects: int = 30,
    seed: int = 0,
    scenario: Scenario | None = None,
) -> World:
    sc = scenario or load_scenario("smoke")
    rng = np.random.default_rng(seed)
    g = 0.5
    size = length_m + 200.0
    canvas = MapCanvas.around(np.zeros(2), int(size / g), g)
    xs, ys = canvas.pixel_centers_map_m()
    X, Y = np.meshgrid(xs, ys)
    height = (relief_m * np.sin(X / 37.0) * np.cos(Y / 53.0) + 0.02 * X).astype(np.float32)
    s = np.arange(0.0, length_m + 0.5, 1.0)
    x = s - length_m / 2
    y = 8.0 * np.sin(2 * np.pi * s / length_m)
    # resample to ~1 m spacing along the curve
    xy = np.stack([x, y], 1)
    d = np.r_[0, np.cumsum(np.hypot(*np.diff(xy, axis=0).T))]
    t = np.arange(0.0, d[-1], 1.0)
    route = np.stack([np.interp(t, d, xy[:, 0]), np.interp(t, d, xy[:, 1])], 1)
    kinds, pts = [], []
    while len(pts) < n_objects:
        p = rng.uniform(-size / 2 + 20, size / 2 - 20, 2)
        if np.min(np.hypot(*(route - p).T)) > 7.0:
            pts.append(p)
            kinds.append(int(rng.integers(0, 3)))
    kind = np.array(kinds, np.uint8)
    pts = np.array(pts, dtype=np.float64).reshape(-1, 2)
    tree = kind == ObjectKind.TREE
    objects = Objects(
        kind=kind,
        xy_map_m=pts,
        ground_z_m=np.zeros(len(kind)),
        trunk_radius_m=np.where(tree, 0.2, 0.0),
        trunk_height_m=np.where(tree, 4.0, 0.0),
        crown_center_height_m=np.where(tree, 6.0, np.where(kind == ObjectKind.BUSH, 0.7, 0.4)),
        crown_radius_m=np.where(tree, 2.5, np.where(kind == ObjectKind.BUSH, 1.0, 0.6)),
        crown_half_height_m=np.where(tree, 3.0, np.where(kind == ObjectKind.BUSH, 0.8, 0.5)),
    )
    world = World(
        scenario=sc,
        geo=GeoFrame(32648, 500000.0, 4270000.0),
        canvas=canvas,
        height_m=height,
        route_xy_map_m=route,
        trails=(Trail(route, 3.2, TrailKind.ROUTE),),
        objects=objects,
    )
    gz = world.height_at(pts)
    object.__setattr__(objects, "ground_z_m", gz)
    return world


# ---- fallback appearance (tests only, used until sim.world.appearance exists) ----------------------------
def _fallback_render_ground(
    world: World, canvas: MapCanvas, season: Season, time_of_day: TimeOfDay, modality: Modality
) -> np.ndarray:
    from scipy.spatial import cKDTree

    xs, ys = canvas.pixel_centers_map_m()
    X, Y = np.meshgrid(xs, ys)
    d = cKDTree(world.route_xy_map_m).query(np.stack([X.ravel(), Y.ravel()], 1))[0].reshape(X.shape)
    trail = d < 1.6
    pattern = (np.floor(X * 2) + np.floor(Y * 2)) % 2  # 0.5 m checker: visible texture detail
    if modality is Modality.IR:
        v = np.where(trail, 170, 90) + 20 * pattern
        return np.repeat(v[..., None], 3, axis=2).astype(np.uint8)
    rgb = np.where(trail[..., None], [150, 120, 85], [70, 120, 50]) + (15 * pattern)[..., None]
    return rgb.astype(np.uint8)


def _fallback_object_colors(world: World, season: Season, time_of_day: TimeOfDay, modality: Modality):
    k = len(world.objects)
    if modality is Modality.IR:
        return np.full((k, 3), 120, np.uint8), np.full((k, 3), 140, np.uint8)
    return np.tile(np.array([[40, 90, 35]], np.uint8), (k, 1)), np.tile(
        np.array([[90, 65, 40]], np.uint8), (k, 1)
    )


def ensure_appearance() -> None:
    """Register the fallback appearance module if the real one is not there yet."""
    try:
        import sim.world.appearance  # noqa: F401
    except ImportError:
        mod = types.ModuleType("sim.world.appearance")
        mod.render_ground = _fallback_render_ground
        mod.object_colors = _fallback_object_colors
        sys.modules["sim.world.appearance"] = mod
