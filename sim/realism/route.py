"""The planned route as a person digitised it from the satellite image, and a driver who wanders on the trail.

Digitised route: a person clicks vertices along the trail they see on the map, every 5-20 m, each a little off
the centreline (a slowly varying error: the eye follows one edge for a while, then the other), and joins them
with straight lines, which cuts every bend by the chord's sagitta L^2 / (8 R). Drawn on the misregistered image,
the route carries the map's georegistration error too (sim.realism.georegistration), so route and map agree
with each other, not with the world.

Wandering driver: the vehicle drives the real trail, not the prior; a person at the wheel does not hold the
centreline but drifts slowly across the track (standard deviation of lateral position, SDLP, about 0.2 m for
sober drivers on a highway lane: Verster & Roth 2011; a rough, unmarked trail gives no less), within the room
the trail leaves beside the vehicle.
`wander_offsets` gives that slow offset as a function of arc length for sim.control.RouteFollower.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.spatial import cKDTree

from sim.realism.georegistration import ComposedDisplacement, Displacement
from sim.realism.map_config import MapRealismConfig, RouteRealismConfig, effect_rng
from sim.realism.satellite import map_is_misregistered, map_misregistration
from sim.world.model import World
from sim.world.trails import STEP_M, resample_polyline


def _arc_length(xy: np.ndarray) -> np.ndarray:
    return np.r_[0.0, np.cumsum(np.hypot(*np.diff(xy, axis=0).T))]


def correlated_process(
    n: int, step_m: float, std: float, correlation_m: float, limit: float, rng: np.random.Generator
) -> np.ndarray:
    """(n,) a smooth zero-mean random process sampled every step_m: white noise filtered by a Gaussian of
    correlation_m (std, metres), scaled to a marginal std of `std`, clipped to [-limit, limit]."""
    white = rng.normal(0.0, 1.0, n)
    if std == 0.0 or n == 0:
        return np.zeros(n)
    sigma = correlation_m / step_m
    smooth = gaussian_filter1d(white, sigma, mode="reflect")
    # white noise of unit variance through a unit-sum Gaussian of std sigma samples has variance 1/(2 sigma sqrt(pi))
    smooth *= math.sqrt(2.0 * max(sigma, 0.5) * math.sqrt(math.pi))
    return np.clip(std * smooth, -limit, limit)


def _left_normals(xy: np.ndarray) -> np.ndarray:
    """(N,2) unit normals to the left of a 1 m polyline (tangent smoothed over ~3 m)."""
    t = np.gradient(gaussian_filter1d(xy, 1.5, axis=0, mode="nearest"), axis=0)
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)
    return np.stack([-t[:, 1], t[:, 0]], axis=1)


def digitise_route(
    centerline_xy_m: np.ndarray, cfg: RouteRealismConfig, rng: np.random.Generator
) -> np.ndarray:
    """The route a person digitised along `centerline_xy_m` (N,2) map metres (the trail as the map shows it),
    resampled at 1 m: the polyline through `digitised_vertices`. Returns (M,2) map metres. Disabled: the
    centreline unchanged."""
    xy = np.asarray(centerline_xy_m, dtype=np.float64)
    if not cfg.enabled:
        _check_polyline(xy)
        return xy.copy()
    return resample_polyline(digitised_vertices(xy, cfg, rng), STEP_M)


def _check_polyline(xy: np.ndarray) -> None:
    if xy.ndim != 2 or xy.shape[1] != 2 or len(xy) < 2:
        raise ValueError(f"centerline_xy_m must be an (N>=2, 2) polyline, got shape {xy.shape}")


def digitised_vertices(
    centerline_xy_m: np.ndarray, cfg: RouteRealismConfig, rng: np.random.Generator
) -> np.ndarray:
    """(V,2) the clicked vertices: every U(vertex_spacing_min_m, vertex_spacing_max_m) of arc length along the
    centreline (N,2) (both ends included), each offset sideways by a correlated error (lateral_error_std_m,
    clipped at 3 std). Draws: the spacings, then the error process (one normal per metre of route)."""
    xy = np.asarray(centerline_xy_m, dtype=np.float64)
    _check_polyline(xy)
    dense = resample_polyline(xy, STEP_M)
    s = _arc_length(dense)
    n_max = int(s[-1] / cfg.vertex_spacing_min_m) + 2
    steps = rng.uniform(cfg.vertex_spacing_min_m, cfg.vertex_spacing_max_m, n_max)
    sv = np.r_[0.0, np.cumsum(steps)]
    sv = sv[sv < s[-1] - 0.5 * cfg.vertex_spacing_min_m]
    sv = np.r_[sv, s[-1]]
    err = correlated_process(
        len(dense), STEP_M, cfg.lateral_error_std_m, cfg.lateral_error_correlation_m, cfg.max_lateral_error_m, rng
    )
    normal = _left_normals(dense)
    px = np.interp(sv, s, dense[:, 0])
    py = np.interp(sv, s, dense[:, 1])
    e = np.interp(sv, s, err)
    nx = np.interp(sv, s, normal[:, 0])
    ny = np.interp(sv, s, normal[:, 1])
    nn = np.maximum(np.hypot(nx, ny), 1e-12)
    return np.stack([px + e * nx / nn, py + e * ny / nn], axis=1)


def wander_offsets(route_xy_map_m: np.ndarray, cfg: RouteRealismConfig, rng: np.random.Generator) -> np.ndarray:
    """(N,) the driver's lateral offset (metres, + = left) at each vertex of the route (N,2): a correlated
    process (wander_std_m, wander_correlation_m) clipped to +-wander_max_m, tapered in over the first 10 m (the
    vehicle starts on the centreline). Disabled: zeros."""
    route = np.asarray(route_xy_map_m, dtype=np.float64)
    s = _arc_length(route)
    if not cfg.wander_enabled:
        return np.zeros(len(route))
    grid = np.arange(0.0, s[-1] + STEP_M, STEP_M)
    off = correlated_process(len(grid), STEP_M, cfg.wander_std_m, cfg.wander_correlation_m, cfg.wander_max_m, rng)
    off *= np.clip(grid / 10.0, 0.0, 1.0)
    return np.interp(s, grid, off)


def displayed_positions(xy_map_m: np.ndarray, displacement: Displacement | ComposedDisplacement) -> np.ndarray:
    """(N,2) where features truly at xy_map_m (N,2) appear on a map misregistered by `displacement`
    (a georegistration.Displacement, given at displayed positions): q with q - d(q) = p, by fixed-point
    iteration, to 0.1 mm (it contracts by the field's strain, a few 1e-2 for a warp over hundreds of metres)."""
    p = np.asarray(xy_map_m, dtype=np.float64)
    q = p + displacement.at(p)
    for _ in range(50):
        q_next = p + displacement.at(q)
        done = np.abs(q_next - q).max(initial=0.0) < 1e-4
        q = q_next
        if done:
            break
    return q


def planned_route(world: World, map_realism: MapRealismConfig) -> np.ndarray:
    """(M,2) the route the localizer is given: the world's true centreline as the (misregistered) satellite map
    shows it (the map's own field, satellite.map_misregistration), then digitised from the scenario seed's
    'route' stream."""
    xy = np.asarray(world.route_xy_map_m, dtype=np.float64)
    if map_is_misregistered(world, map_realism):
        xy = displayed_positions(xy, map_misregistration(world, map_realism))
    return digitise_route(xy, map_realism.route, effect_rng(world.scenario.seed, "route"))


def follower_offsets(
    route_xy_map_m: np.ndarray, map_realism: MapRealismConfig | None, seed: int
) -> np.ndarray | None:
    """The `lateral_offset_m` argument of sim.control.RouteFollower for this route (N,2) (the true trail) under
    map_realism (a MapRealismConfig) and the scenario seed: None when the driver does not wander."""
    if map_realism is None or not map_realism.route.wander_enabled:
        return None
    return wander_offsets(route_xy_map_m, map_realism.route, effect_rng(seed, "wander"))


def shown_on_map(world: World, xy_map_m: np.ndarray) -> np.ndarray | None:
    """(N,2) where this world's prior map shows the true positions xy_map_m (N,2): the truth moved by the map's
    georegistration error, for scoring what a map-based method adds to the map's own error (the positions
    themselves for a map registered exactly). None for the user's own GeoTIFF: its error is unknown here."""
    mr = world.scenario.realism.map_realism
    if world.scenario.satellite.geotiff_path:
        return None
    if not map_is_misregistered(world, mr):
        return np.array(xy_map_m, dtype=np.float64)
    return displayed_positions(xy_map_m, map_misregistration(world, mr))


def prior_errors(world: World) -> dict[str, float]:
    """How far the localizer's prior lies from the truth, for the run's metadata (never given to the localizer):
    the planned route's distance from the true centreline (RMS and max over its vertices, metres) and, with a
    georegistration error, the map's displacement along the true route (RMS of its length, metres)."""
    true = world.route_xy_map_m
    d_route = cKDTree(true).query(world.prior_route_xy_map_m)[0]
    out = {"route_offset_rms_m": float(np.sqrt(np.mean(d_route**2))), "route_offset_max_m": float(d_route.max())}
    mr = world.scenario.realism.map_realism
    if map_is_misregistered(world, mr) and not world.scenario.satellite.geotiff_path:
        d = map_misregistration(world, mr).at(true)
        out["map_offset_rms_m"] = float(np.sqrt(np.mean(np.sum(d**2, axis=1))))
    return {k: round(v, 3) for k, v in out.items()}
