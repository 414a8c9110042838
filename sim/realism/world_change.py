"""The world changed between the satellite's capture and the drive: the MAP is the old state, the DRIVE the new.

Imagery in a prior map is months to years old (Google Earth / Bing imagery dates vary widely and are often years
old outside cities: Lesiv et al. 2018). Meanwhile (no source gives rates for these; the defaults are small,
conservative choices, see scenes/README.md):
- a side trail the map shows has overgrown: it is grass at drive time (`overgrown_side_trails`);
- vehicles have made a new track that the map lacks (`new_tracks`): it branches off the route like a side trail
  and ends at the first tree, bush or rock in its way;
- vegetation has grown over the trail edges: every trail is narrower at drive time by `edge_growth_m` per side;
- puddles lie on the trail at drive time (`puddles_per_km`): water in the ruts or the centre.

`change_world` returns the drive-time World: its `trails` are the new state, `capture_trails` the old one (what
sim.world.orthophoto.satellite_map renders through World.at_capture) and `changes` lists every change (also for
the run's metadata: WorldChange.describe). The drive-time ground (MuJoCo textures, the BEV oracle) needs no
builder change: it renders `world.trails`, and sim.world.appearance.ground_layers applies `apply_puddles`.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
from scipy.spatial import cKDTree

from sim.realism.map_config import WorldChangeConfig
from sim.world.appearance import RUT_CENTER_M
from sim.world.landcover import _dense
from sim.world.model import LandCover, Trail, TrailKind, World, WorldChange
from sim.world.terrain import hills_points
from sim.world.trails import STEP_M, _side_trails, polyline_length
from simimap.geo import MapCanvas

MIN_TRACK_M = 30.0  # a new track shorter than this (it met an object at once) is not laid


NEW_TRACK_TRIES = 8  # candidate tracks per wanted track (a candidate may meet an object at once)


def _new_tracks(world: World, cfg: WorldChangeConfig, rng: np.random.Generator) -> list[Trail]:
    """Tracks branching off the route (sim.world.trails._side_trails' geometry), each cut at the first object
    it would run into (no tree stands on a track that vehicles made); up to NEW_TRACK_TRIES candidates each."""
    if cfg.new_tracks == 0:
        return []
    sc = world.scenario
    tcfg = sc.trails.model_copy(update={"junctions": 1, "side_trail_width_m": cfg.new_track_width_m})
    route = world.route_xy_map_m
    lo = route.min(axis=0) - sc.satellite.margin_m + 5.0
    hi = route.max(axis=0) + sc.satellite.margin_m - 5.0
    ob = world.objects
    tree = cKDTree(ob.xy_map_m) if len(ob) else None
    reach = np.where(ob.trunk_radius_m > 0, np.maximum(ob.trunk_radius_m, 0.0), ob.crown_radius_m)
    out: list[Trail] = []
    for _ in range(cfg.new_tracks * NEW_TRACK_TRIES):
        if len(out) == cfg.new_tracks:
            break
        for line in _side_trails(tcfg, route, lo, hi, rng, lambda xy: hills_points(sc.terrain, sc.seed, xy)):
            if tree is not None:
                d, k = tree.query(_dense(line))
                bad = np.flatnonzero(d < reach[k] + 0.5 * cfg.new_track_width_m + 0.3)
                if len(bad):
                    line = line[: max(2, int(bad[0] * 0.5 / STEP_M))]  # _dense samples every 0.5 m
            if polyline_length(line) >= MIN_TRACK_M:
                out.append(Trail(line, cfg.new_track_width_m, TrailKind.SIDE))
    return out


def _puddles(route: np.ndarray, cfg: WorldChangeConfig, rng: np.random.Generator) -> list[WorldChange]:
    """Puddles on the route: Poisson count per km, uniform along it, in a rut or the centre."""
    length = polyline_length(route)
    n = int(rng.poisson(cfg.puddles_per_km * length / 1000.0))
    s = rng.uniform(5.0, max(length - 5.0, 5.0), n)
    side = rng.choice(np.array([-RUT_CENTER_M, 0.0, RUT_CENTER_M]), n)
    r = rng.uniform(cfg.puddle_radius_min_m, cfg.puddle_radius_max_m, n)
    sr = np.r_[0.0, np.cumsum(np.hypot(*np.diff(route, axis=0).T))]
    p = np.stack([np.interp(s, sr, route[:, 0]), np.interp(s, sr, route[:, 1])], axis=1)
    a = np.stack([np.interp(s - 1, sr, route[:, 0]), np.interp(s - 1, sr, route[:, 1])], axis=1)
    b = np.stack([np.interp(s + 1, sr, route[:, 0]), np.interp(s + 1, sr, route[:, 1])], axis=1)
    t = (b - a) / np.maximum(np.linalg.norm(b - a, axis=1, keepdims=True), 1e-9)
    c = p + side[:, None] * np.stack([-t[:, 1], t[:, 0]], axis=1)
    return [WorldChange("puddle", c[i : i + 1], float(r[i])) for i in range(n)]


def change_world(world: World, cfg: WorldChangeConfig, rng: np.random.Generator) -> World:
    """The drive-time World of a captured `world`: trails overgrown, new tracks, narrower trails, puddles
    (see the module doc). Disabled (or nothing to change): `world` itself. Draws, in order: the overgrown side
    trails, the new tracks, the puddles."""
    if not cfg.enabled:
        return world
    captured = world.trails if world.capture_trails is None else world.capture_trails
    changes: list[WorldChange] = []
    side = [i for i, t in enumerate(world.trails) if t.kind == TrailKind.SIDE]
    k = min(cfg.overgrown_side_trails, len(side))
    gone = set(rng.choice(np.array(side, dtype=int), k, replace=False).tolist()) if k else set()
    changes += [
        WorldChange("overgrown_side_trail", world.trails[i].xy_map_m, world.trails[i].width_m) for i in sorted(gone)
    ]
    tracks = _new_tracks(world, cfg, rng)
    changes += [WorldChange("new_track", t.xy_map_m, t.width_m) for t in tracks]
    drive = [t for i, t in enumerate(world.trails) if i not in gone] + tracks
    if cfg.edge_growth_m > 0:
        # never narrower than 70 % of the width: the trail is still driven
        drive = [dataclasses.replace(t, width_m=max(t.width_m - 2 * cfg.edge_growth_m, 0.7 * t.width_m)) for t in drive]
        changes.append(WorldChange("edge_growth", world.route_xy_map_m[:1], cfg.edge_growth_m))
    changes += _puddles(world.route_xy_map_m, cfg, rng)
    return dataclasses.replace(
        world, trails=tuple(drive), capture_trails=tuple(captured), changes=world.changes + tuple(changes)
    )


def puddle_mask(world: World, canvas: MapCanvas) -> np.ndarray:
    """(H,W) bool: pixels of `canvas` inside a drive-time puddle of world.changes."""
    mask = np.zeros(canvas.shape, np.uint8)
    s = 16.0  # cv2 sub-pixel shift=4
    for ch in world.changes:
        if ch.kind != "puddle":
            continue
        c = canvas.map_to_px(ch.xy_map_m[0])
        r = ch.size_m / canvas.m_per_px
        if -r - 1 <= c[0] <= canvas.width_px + r and -r - 1 <= c[1] <= canvas.height_px + r:
            cv2.circle(mask, (int(round(c[0] * s)), int(round(c[1] * s))), int(round(r * s)), 1, -1, cv2.LINE_8, 4)
    return mask.astype(bool)


def apply_puddles(
    world: World, canvas: MapCanvas, cls: np.ndarray, under: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The drive-time land cover: trail pixels inside a puddle become WATER in both layers (classes with and
    without trails, (H,W) uint8, as sim.world.landcover.cover_layers gives them). Returns new arrays."""
    wet = puddle_mask(world, canvas) & (cls == LandCover.TRAIL)
    if not wet.any():
        return cls, under
    cls, under = cls.copy(), under.copy()
    cls[wet] = LandCover.WATER
    under[wet] = LandCover.WATER
    return cls, under
