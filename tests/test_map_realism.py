"""The field-grade prior map and route (issue 13): satellite from another sensor and day, georegistration
error, a changed world, a digitised route, a wandering driver."""

from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path

import cv2
import numpy as np
import pytest
from pydantic import ValidationError
from scipy.spatial import cKDTree

from sim.control import RouteFollower
from sim.realism.georegistration import (
    GeoregistrationConfig,
    draw_displacement,
    rigid_displacement,
    stated_ce90_m,
    warp_raster,
)
from sim.realism.map_config import MapRealismConfig, effect_rng
from sim.realism.route import (
    RouteRealismConfig,
    digitise_route,
    digitised_vertices,
    displayed_positions,
    follower_offsets,
    wander_offsets,
)
from sim.realism.satellite import (
    SATELLITE_TEXTURE_TAG,
    draw_capture,
    jpeg_roundtrip,
    map_displacement,
    native_resolution,
)
from sim.realism.world_change import WorldChangeConfig
from sim.scenario import Season, TimeOfDay, load_scenario
from sim.world.appearance import ground_layers, render_ground
from sim.world.generate import generate_world
from sim.world.landcover import trail_mask
from sim.world.model import LandCover, Objects
from sim.world.orthophoto import CaptureLook, _draw_crowns, render_orthophoto, satellite_map
from sim.world.trails import resample_polyline
from simimap.geo import GeoFrame, GeoRaster, MapCanvas
from simimap.types import Modality

# SHA-256 of satellite_map(smoke world).pixels, recorded on the branch base (780f88c) before any change
SMOKE_SATELLITE_SHA256 = "b71c2fbaf2e9583caa3bc26dac376bca2956543a5a708ec7f525f02cf195fe3b"


@pytest.fixture(scope="module")
def smoke():
    """The smoke world in the ideal profile: today's exact map and route (the field effects are switched on by
    the tests, one at a time)."""
    return generate_world(load_scenario("smoke").with_overrides(**{"realism.profile": "ideal"}))


def _sha(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()


def test_ideal_satellite_is_todays_image_byte_for_byte(smoke):
    assert _sha(satellite_map(smoke).pixels) == SMOKE_SATELLITE_SHA256


# ---- ideal: nothing changes --------------------------------------------------------------------------------


def test_ideal_map_realism_changes_nothing(smoke):
    ideal = MapRealismConfig.ideal()
    w = generate_world(smoke.scenario, ideal)
    assert w.capture_trails is None and w.planned_route_xy_map_m is None and w.changes == ()
    np.testing.assert_array_equal(w.prior_route_xy_map_m, smoke.route_xy_map_m)
    np.testing.assert_array_equal(w.objects.xy_map_m, smoke.objects.xy_map_m)
    assert _sha(satellite_map(w, ideal).pixels) == SMOKE_SATELLITE_SHA256
    assert follower_offsets(smoke.route_xy_map_m, ideal, smoke.scenario.seed) is None


# ---- the scenario's [realism] profile decides ---------------------------------------------------------------


def test_field_profile_scenario_gets_the_field_map_and_route(smoke):
    field = load_scenario("smoke")  # packaged scenes are in the field profile
    assert field.realism.map_realism == MapRealismConfig.field()
    w = generate_world(field)
    assert w.capture_trails is not None and w.planned_route_xy_map_m is not None and w.changes
    assert w.planned_route_xy_map_m.shape[1] == 2
    assert np.abs(w.prior_route_xy_map_m[0] - w.route_xy_map_m[0]).max() > 0.0
    ideal_pixels = satellite_map(smoke).pixels
    pixels = satellite_map(w).pixels
    assert pixels.shape == ideal_pixels.shape and not np.array_equal(pixels, ideal_pixels)
    np.testing.assert_array_equal(pixels, satellite_map(w, MapRealismConfig.field()).pixels)
    assert follower_offsets(w.route_xy_map_m, field.realism.map_realism, field.seed) is not None


def test_one_key_switches_one_map_effect(smoke):
    # field with the satellite and georegistration off: the image is today's exact one (the map shows the world
    # at capture, before the world changed), the route is still digitised and the world still changed
    off = load_scenario("smoke").with_overrides(
        **{"realism.satellite.enabled": False, "realism.georegistration.enabled": False})
    w = generate_world(off)
    assert w.planned_route_xy_map_m is not None and w.capture_trails is not None
    assert _sha(satellite_map(w).pixels) == SMOKE_SATELLITE_SHA256
    # ideal plus the route alone: only the route changes, the world is today's
    route_only = smoke.scenario.with_overrides(**{"realism.route.enabled": True})
    mr = route_only.realism.map_realism
    assert mr.route.enabled and not (mr.satellite.enabled or mr.georegistration.enabled or mr.world_change.enabled)
    assert not mr.route.wander_enabled
    w = generate_world(route_only)
    assert w.capture_trails is None and w.planned_route_xy_map_m is not None
    assert _sha(satellite_map(w).pixels) == SMOKE_SATELLITE_SHA256
    assert not route_only.realism.is_ideal and smoke.scenario.realism.is_ideal


# ---- georegistration ---------------------------------------------------------------------------------------


def _blobs(canvas: MapCanvas, xy_map_m: np.ndarray, sigma_px: float = 2.0) -> np.ndarray:
    """(H,W) float32 image of Gaussian dots centred exactly at map points (N,2)."""
    rows, cols = np.mgrid[0 : canvas.height_px, 0 : canvas.width_px].astype(np.float64)
    img = np.zeros(canvas.shape)
    for c, r in canvas.map_to_px(xy_map_m):
        img += np.exp(-((cols - c) ** 2 + (rows - r) ** 2) / (2 * sigma_px**2))
    return img.astype(np.float32)


def _centroid(img: np.ndarray, near_colrow: np.ndarray, half: int = 9) -> np.ndarray:
    c0, r0 = np.round(near_colrow).astype(int)
    win = img[r0 - half : r0 + half + 1, c0 - half : c0 + half + 1].astype(np.float64)
    rr, cc = np.mgrid[r0 - half : r0 + half + 1, c0 - half : c0 + half + 1]
    return np.array([(win * cc).sum() / win.sum(), (win * rr).sum() / win.sum()])


@pytest.mark.parametrize(
    "cfg",
    [
        GeoregistrationConfig(enabled=True, offset_std_m=3.0, warp_rms_m=1.5, warp_wavelength_m=60.0),
        GeoregistrationConfig(enabled=True, offset_std_m=0.0, warp_rms_m=0.0, rotation_std_deg=3.0),
    ],
    ids=["offset+warp", "rotation"],
)
def test_warp_moves_features_by_exactly_its_field(cfg):
    canvas = MapCanvas(-40.0, 30.0, 0.2, 400, 300)
    rng = np.random.default_rng(5)
    true_xy = np.stack([rng.uniform(-30, 30, 12), rng.uniform(-20, 20, 12)], axis=1)
    disp = draw_displacement(canvas, cfg, np.random.default_rng(11))
    field = disp.on_canvas(canvas)
    np.testing.assert_allclose(field[123, 45], disp.at(canvas.px_to_map(np.array([45.0, 123.0]))), atol=1e-5)
    assert np.abs(field).max() > 0.5  # the test is not vacuous: features move by metres
    src = GeoRaster(_blobs(canvas, true_xy), canvas, GeoFrame(32648, 500000.0, 4270000.0))
    out = warp_raster(src, field)
    assert out.canvas == canvas and out.geo == src.geo  # it still claims the true georeference
    for p in true_xy:
        q_guess = canvas.map_to_px(p + disp.at(p))
        q = _centroid(out.pixels, q_guess)
        # the dot seen at q is the feature truly at q - d(q)
        back = canvas.map_to_px(canvas.px_to_map(q) - disp.at(canvas.px_to_map(q)))
        np.testing.assert_allclose(back, canvas.map_to_px(p), atol=0.1)
        np.testing.assert_allclose(displayed_positions(p[None], disp)[0], canvas.px_to_map(q), atol=0.1 * 0.2)


def test_rigid_misregistration_shifts_an_rgb_checkerboard():
    canvas = MapCanvas(0.0, 40.0, 0.2, 200, 200)
    rows, cols = np.mgrid[0:200, 0:200]
    board = (((rows // 20) + (cols // 20)) % 2 * 200 + 20).astype(np.uint8)
    src = GeoRaster(np.repeat(board[..., None], 3, axis=2), canvas, GeoFrame(32648, 500000.0, 4270000.0))
    field = rigid_displacement(np.array([2.0, -1.0])).on_canvas(canvas)  # 10 px east, 5 px south
    out = warp_raster(src, field).pixels
    np.testing.assert_array_equal(out[30:180, 30:180], src.pixels[25:175, 20:170])


def test_field_satellite_misregistered_but_claims_true_frame(smoke):
    geo_cfg = GeoregistrationConfig(enabled=True, offset_std_m=3.0, warp_rms_m=0.0)  # a uniform shift
    only_geo = MapRealismConfig(georegistration=geo_cfg)
    sat = satellite_map(smoke, only_geo)
    ideal = satellite_map(smoke)
    assert sat.canvas == ideal.canvas and sat.geo == ideal.geo
    d = map_displacement(smoke, only_geo)
    shift_px = np.median(d.reshape(-1, 2), axis=0) / ideal.canvas.m_per_px * np.array([1.0, -1.0])  # col, row
    # phase correlation of the two images recovers the field's (nearly uniform) shift
    g0 = cv2.cvtColor(ideal.pixels, cv2.COLOR_RGB2GRAY).astype(np.float32)
    g1 = cv2.cvtColor(sat.pixels, cv2.COLOR_RGB2GRAY).astype(np.float32)
    (dc, dr), _ = cv2.phaseCorrelate(g0, g1)
    np.testing.assert_allclose([dc, dr], shift_px, atol=0.5)
    assert np.hypot(*shift_px) > 2.0


@pytest.mark.parametrize(("cfg", "rel"), [
    (GeoregistrationConfig(enabled=True), 0.05),
    (GeoregistrationConfig(enabled=True, offset_std_m=0.5, warp_rms_m=1.5), 0.05),
    # a rotation's displacement grows with the distance from the centre: heavier-tailed than the circular normal
    # that a CE90 describes, so the statement is 9 % short here
    (GeoregistrationConfig(enabled=True, offset_std_m=0.2, warp_rms_m=0.2, rotation_std_deg=0.05), 0.12),
])
def test_stated_accuracy_is_the_drawn_misregistrations_ce90(cfg, rel):
    """The CE90 a field map states is the 90th percentile of the displacement its own section draws: over many
    draws (seeds), at points spread over the canvas."""
    canvas = MapCanvas(-1000.0, 1000.0, 1.0, 2000, 2000)
    rng = np.random.default_rng(5)
    pts = rng.uniform(-1000.0, 1000.0, (50, 2))
    d = np.concatenate([draw_displacement(canvas, cfg, np.random.default_rng(s)).at(pts) for s in range(400)])
    measured = np.percentile(np.linalg.norm(d, axis=1), 90)
    assert stated_ce90_m(cfg, canvas) == pytest.approx(measured, rel=rel)
    assert stated_ce90_m(cfg.model_copy(update={"enabled": False}), canvas) is None


def test_field_map_states_its_accuracy_and_the_exact_map_none(smoke):
    assert satellite_map(smoke).ce90_m is None
    only_geo = MapRealismConfig(georegistration=GeoregistrationConfig(enabled=True))
    sat = satellite_map(smoke, only_geo)
    assert sat.ce90_m == pytest.approx(stated_ce90_m(only_geo.georegistration, sat.canvas)) and sat.ce90_m > 2.0


def test_planned_route_is_drawn_on_the_misregistered_map(smoke):
    only_geo = MapRealismConfig(georegistration=GeoregistrationConfig(enabled=True, offset_std_m=3.0))
    w = generate_world(smoke.scenario, only_geo)
    canvas = satellite_map(smoke).canvas
    disp = draw_displacement(canvas, only_geo.georegistration, effect_rng(smoke.scenario.seed, "georegistration"))
    q = w.prior_route_xy_map_m
    # every route point sits where the map shows the true centreline: q - d(q) is on the true route
    np.testing.assert_allclose(q - disp.at(q), smoke.route_xy_map_m, atol=1e-3)
    assert np.abs(q - smoke.route_xy_map_m).max() > 1.0
    # the world itself did not move
    np.testing.assert_array_equal(w.route_xy_map_m, smoke.route_xy_map_m)
    np.testing.assert_array_equal(w.height_m, smoke.height_m)


# ---- digitised route and the wandering driver --------------------------------------------------------------


def _bendy_centreline() -> tuple[np.ndarray, float]:
    """A 2.3 km 1 m polyline of straights and arcs (radius >= 40 m) and its largest curvature (1/m)."""
    kappa = np.concatenate(
        [np.zeros(300), np.full(250, 1 / 60.0), np.zeros(200), np.full(200, -1 / 40.0), np.zeros(400),
         np.full(300, 1 / 100.0), np.zeros(350), np.full(150, -1 / 45.0), np.zeros(150)]
    )
    th = np.cumsum(kappa)
    xy = np.r_[np.zeros((1, 2)), np.cumsum(np.stack([np.cos(th), np.sin(th)], axis=1), axis=0)]
    return xy, 1 / 40.0


def _lateral(xy: np.ndarray, centreline: np.ndarray) -> np.ndarray:
    dense = resample_polyline(centreline, 0.05)
    return cKDTree(dense).query(xy)[0]


def test_digitised_route_stays_within_its_stated_error():
    line, kmax = _bendy_centreline()
    cfg = RouteRealismConfig(enabled=True)
    for seed in range(3):
        verts = digitised_vertices(line, cfg, np.random.default_rng(seed))
        gaps = np.hypot(*np.diff(verts, axis=0).T)
        # clicked every 5-20 m of arc (a chord across a bend is a little shorter than its arc)
        assert gaps[:-1].min() > 0.95 * cfg.vertex_spacing_min_m - 2 * cfg.max_lateral_error_m / 10
        assert gaps.max() <= cfg.vertex_spacing_max_m + 2 * cfg.max_lateral_error_m
        route = digitise_route(line, cfg, np.random.default_rng(seed))
        np.testing.assert_allclose(np.hypot(*np.diff(route, axis=0).T), 1.0, atol=0.05)
        lat = _lateral(route, line)
        sagitta = cfg.vertex_spacing_max_m**2 * kmax / 8.0  # a chord of the longest spacing on the tightest bend
        assert lat.max() <= cfg.max_lateral_error_m + sagitta + 0.05
        rms = float(np.sqrt(np.mean(lat**2)))
        assert 0.5 * cfg.lateral_error_std_m < rms < 1.5 * cfg.lateral_error_std_m, rms
        # the error is correlated along the route, not white: neighbours 1 m apart are nearly equal
        assert np.abs(np.diff(lat)).mean() < 0.1 * cfg.lateral_error_std_m


def test_digitised_route_cuts_corners():
    r = 50.0
    th = np.arange(0.0, np.pi, 1.0 / r)
    arc = r * np.stack([np.cos(th), np.sin(th)], axis=1)
    cfg = RouteRealismConfig(enabled=True, lateral_error_std_m=0.0, vertex_spacing_min_m=15.0)
    route = digitise_route(arc, cfg, np.random.default_rng(0))
    radius = np.hypot(*route.T)
    assert radius.max() <= r + 1e-6  # never outside the bend
    assert radius.min() < r - 0.3  # chords cut inside it
    assert r - radius.min() <= 20.0**2 / (8 * r) + 1e-6


def _drive(route: np.ndarray, offsets: np.ndarray | None) -> np.ndarray:
    """Kinematic bicycle (rear axle reference) steered by the follower at 0.05 s steps: the cross-track (m)."""
    f = RouteFollower(route, 5.0, 2.0, -1.0, 0.6, lateral_offset_m=offsets)
    xy, yaw, v = route[0].astype(float), f.heading_at(0.0), 0.0
    cross = []
    for _ in range(20000):
        out = f.update(xy, yaw, v)
        if out.done:
            break
        v += np.clip(out.speed_m_s - v, -0.1, 0.1)
        rear = xy + -1.0 * np.array([np.cos(yaw), np.sin(yaw)])
        rear = rear + v * 0.05 * np.array([np.cos(yaw), np.sin(yaw)])
        yaw += v * 0.05 * np.tan(out.steer_rad) / 2.0
        xy = rear + 1.0 * np.array([np.cos(yaw), np.sin(yaw)])
        cross.append((out.progress_m, out.cross_track_m))
    return np.array(cross)


def test_driver_wanders_slowly_within_the_trail():
    line, _ = _bendy_centreline()
    cfg = RouteRealismConfig(wander_enabled=True)
    offsets = wander_offsets(line, cfg, np.random.default_rng(3))
    assert np.abs(offsets).max() <= cfg.wander_max_m + 1e-12
    assert 0.5 * cfg.wander_std_m < np.std(offsets) < 1.5 * cfg.wander_std_m
    straight = _drive(line, None)
    wander = _drive(line, offsets)
    assert np.abs(straight[50:, 1]).max() < 0.4  # today's follower holds the centreline (bends included)
    s_arc = np.r_[0.0, np.cumsum(np.hypot(*np.diff(line, axis=0).T))]
    want = np.interp(wander[:, 0], s_arc, offsets)
    keep = wander[:, 0] > 20.0
    # it follows its own offset (not the centreline), and stays within the trail's spare width
    assert np.corrcoef(wander[keep, 1], want[keep])[0, 1] > 0.8
    assert np.abs(wander[keep, 1]).max() < cfg.wander_max_m + 0.3
    assert np.std(wander[keep, 1]) > 2 * np.std(straight[straight[:, 0] > 20.0, 1])


def test_wander_offsets_must_match_the_route():
    line, _ = _bendy_centreline()
    with pytest.raises(ValueError, match="lateral_offset_m"):
        RouteFollower(line, 5.0, 2.0, -1.0, 0.6, lateral_offset_m=np.zeros(5))


# ---- the satellite of another sensor and day ---------------------------------------------------------------


def _lum(img: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(img, cv2.COLOR_RGB2GRAY).astype(np.float32)


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    a, b = a - a.mean(), b - b.mean()
    return float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum()))


def test_own_texture_decorrelates_fine_detail_but_keeps_coarse_structure(smoke):
    mid = smoke.route_xy_map_m[len(smoke.route_xy_map_m) // 2]
    canvas = MapCanvas.around(mid + np.array([0.0, 40.0]), 400, 0.2)
    ground = _lum(render_ground(smoke, canvas, Season.SUMMER, TimeOfDay.DAY, Modality.RGB))
    today = _lum(render_orthophoto(smoke, canvas))
    own = _lum(render_orthophoto(smoke, canvas, CaptureLook(texture_tag=SATELLITE_TEXTURE_TAG)))

    def fine(x: np.ndarray) -> np.ndarray:  # detail at the 0.2 m pixel scale
        return x - cv2.GaussianBlur(x, (0, 0), 1.0)

    def coarse(x: np.ndarray) -> np.ndarray:  # structure above 4 m
        return cv2.GaussianBlur(x, (0, 0), 4.0 / 0.2)

    fine_today, fine_own = _corr(fine(today), fine(ground)), _corr(fine(own), fine(ground))
    assert fine_today > 0.7  # today's satellite repeats the ground's own grain
    assert fine_own < 0.3 and fine_own < fine_today - 0.4
    assert _corr(coarse(own), coarse(ground)) > 0.85
    assert _corr(coarse(own), coarse(ground)) > _corr(coarse(today), coarse(ground)) - 0.05


def test_native_resolution_makes_colour_coarser_than_brightness():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (200, 200, 3), dtype=np.uint8)
    out = native_resolution(img, 0.2, 0.4, 1.6)
    ycc_in = cv2.cvtColor(img, cv2.COLOR_RGB2YCrCb).astype(np.float32)
    ycc = cv2.cvtColor(out, cv2.COLOR_RGB2YCrCb).astype(np.float32)

    def detail(ch: np.ndarray) -> float:
        return float(np.std(ch - cv2.GaussianBlur(ch, (0, 0), 1.0)))

    assert detail(ycc[..., 0]) < 0.8 * detail(ycc_in[..., 0])
    assert detail(ycc[..., 1]) < 0.5 * detail(ycc[..., 0])  # chroma keeps less fine detail than luminance
    np.testing.assert_array_equal(native_resolution(img, 0.2, 0.2, 0.2), img)  # native = delivered: no-op


def _objects_slice(world, k0: int, k1: int):
    ob = world.objects
    sub = Objects(*(getattr(ob, f.name)[k0:k1] for f in dataclasses.fields(Objects)))
    return dataclasses.replace(world, objects=sub)


def test_relief_displacement_moves_crowns_away_from_the_sensor_not_their_shadows(smoke):
    tall = int(np.argmax(smoke.objects.crown_center_height_m))
    w = _objects_slice(smoke, tall, tall + 1)
    h = float(w.objects.crown_center_height_m[0])
    canvas = MapCanvas.around(w.objects.xy_map_m[0], 240, 0.2)
    shift = (0.15, -0.1)  # the sensor in the north-west: a crown at h metres appears (0.15 h, -0.1 h) away
    crowns = []
    for look in (CaptureLook(), CaptureLook(relief_shift=shift)):
        img = np.zeros((*canvas.shape, 3), np.uint8)
        _draw_crowns(w, canvas, img, np.array([0]), Season.SUMMER, look)
        rows, cols = np.nonzero(img.max(axis=2) > 0)
        crowns.append(np.array([cols.mean(), rows.mean()]))
    moved_m = (crowns[1] - crowns[0]) * 0.2 * np.array([1.0, -1.0])
    np.testing.assert_allclose(moved_m, h * np.array(shift), atol=0.1)
    # the shadow stays on the ground: away from the crowns, the leaning view is the nadir one
    bare = render_orthophoto(_objects_slice(smoke, 0, 0), canvas)
    flat = render_orthophoto(w, canvas)
    leaning = render_orthophoto(w, canvas, CaptureLook(relief_shift=shift))
    shadow = np.abs(_lum(flat) - _lum(bare)) > 8
    seen = canvas.map_to_px(w.objects.xy_map_m[0] + h * np.array(shift))
    rows, cols = np.mgrid[0 : canvas.height_px, 0 : canvas.width_px]
    r_px = (w.objects.crown_radius_m[0] + 0.5) / 0.2
    off_crowns = (np.hypot(cols - seen[0], rows - seen[1]) > r_px) & (
        np.hypot(*(canvas.map_to_px(w.objects.xy_map_m[0])[:, None, None] - np.stack([cols, rows]))) > r_px
    )
    assert (shadow & off_crowns).sum() > 50
    assert np.abs(_lum(leaning) - _lum(flat))[shadow & off_crowns].mean() < 2.0


def test_field_satellite_is_seeded_and_other_than_today(smoke):
    field = MapRealismConfig.field()
    a = satellite_map(smoke, field)
    b = satellite_map(smoke, field)
    assert _sha(a.pixels) == _sha(b.pixels)
    ideal = satellite_map(smoke)
    assert a.pixels.shape == ideal.pixels.shape and _sha(a.pixels) != SMOKE_SATELLITE_SHA256
    other = smoke.scenario.with_overrides(seed=smoke.scenario.seed + 1)
    look_a = draw_capture(field.satellite, effect_rng(smoke.scenario.seed, "satellite"))
    look_b = draw_capture(field.satellite, effect_rng(other.seed, "satellite"))
    assert look_a != look_b
    assert 120.0 <= look_a.sun_azimuth_deg <= 240.0 and 30.0 <= look_a.sun_elevation_deg <= 65.0
    t = np.hypot(*look_a.relief_shift)
    assert np.tan(np.radians(5.0)) - 1e-9 <= t <= np.tan(np.radians(25.0)) + 1e-9


def test_jpeg_roundtrip_adds_block_artefacts():
    rng = np.random.default_rng(1)
    img = cv2.GaussianBlur(rng.integers(0, 256, (128, 128, 3), dtype=np.uint8), (0, 0), 2.0)
    out = jpeg_roundtrip(img, 30)
    err = np.abs(out.astype(int) - img.astype(int))
    assert 0 < err.mean() < 10
    assert np.array_equal(jpeg_roundtrip(img, 100).shape, img.shape)


# ---- the world changed between capture and drive -----------------------------------------------------------


def test_world_change_map_is_old_drive_is_new(smoke):
    cfg = MapRealismConfig(world_change=WorldChangeConfig(enabled=True, puddles_per_km=60.0))
    w = generate_world(smoke.scenario, cfg)
    kinds = [c.kind for c in w.changes]
    assert kinds.count("overgrown_side_trail") == 1 and kinds.count("new_track") == 1
    assert kinds.count("puddle") >= 3 and "edge_growth" in kinds
    assert all(isinstance(c.describe()["at_xy_map_m"], list) for c in w.changes)
    # only trails and the ground's look changed: terrain, objects and the route's centreline did not
    np.testing.assert_array_equal(w.height_m, smoke.height_m)
    np.testing.assert_array_equal(w.objects.xy_map_m, smoke.objects.xy_map_m)
    np.testing.assert_array_equal(w.route_xy_map_m, smoke.route_xy_map_m)
    for a, b in zip(w.at_capture().trails, smoke.trails, strict=True):
        assert np.array_equal(a.xy_map_m, b.xy_map_m) and (a.width_m, a.kind) == (b.width_m, b.kind)
    new = next(c for c in w.changes if c.kind == "new_track").xy_map_m
    gone = next(c for c in w.changes if c.kind == "overgrown_side_trail").xy_map_m
    probe = np.concatenate([new[5:-5:5], gone[5:-5:5]])
    canvas = satellite_map(smoke).canvas
    cr = np.round(canvas.map_to_px(probe)).astype(int)
    on_drive = trail_mask(w, canvas)[cr[:, 1], cr[:, 0]]
    on_map = trail_mask(w.at_capture(), canvas)[cr[:, 1], cr[:, 0]]
    n_new = len(new[5:-5:5])
    assert on_drive[:n_new].all() and not on_map[:n_new].any()  # a new track the map lacks
    assert on_map[n_new:].all() and not on_drive[n_new:].any()  # a side trail on the map, overgrown since
    # vegetation over the edges: the drive-time route is narrower than the mapped one
    assert w.trails[0].width_m == pytest.approx(smoke.trails[0].width_m - 0.5)
    # puddles: water on the drive-time trail, dry trail on the map
    p = next(c for c in w.changes if c.kind == "puddle")
    local = MapCanvas.around(p.xy_map_m[0], 40, 0.2)
    drive_cls = ground_layers(w, local)[0]
    map_cls = ground_layers(w.at_capture(), local)[0]
    assert drive_cls[20, 20] == LandCover.WATER and map_cls[20, 20] == LandCover.TRAIL
    # the satellite map renders the captured world: identical to today's when only the world changed
    assert _sha(satellite_map(w).pixels) == SMOKE_SATELLITE_SHA256


# ---- validation ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "data, key",
    [
        ({"route": {"lateral_error_std_m": -0.5}}, "lateral_error_std_m"),
        ({"route": {"vertex_spacing_min_m": 30.0}}, "vertex_spacing_min_m"),
        ({"georegistration": {"offset_std_m": -1.0}}, "offset_std_m"),
        ({"georegistration": {"warp_wavelength_m": 1.0}}, "warp_wavelength_m"),
        ({"satellite": {"jpeg_quality": 101}}, "jpeg_quality"),
        ({"satellite": {"pan_gsd_m": 0.5, "ms_gsd_m": 0.3}}, "ms_gsd_m"),
        ({"satellite": {"off_nadir_min_deg": 30.0}}, "off_nadir_min_deg"),
        ({"world_change": {"puddles_per_km": -1}}, "puddles_per_km"),
        ({"world_change": {"puddle_radius_min_m": 2.0}}, "puddle_radius_min_m"),
        ({"satellite": {"jpeg_qualty": 50}}, "jpeg_qualty"),
        ({"weather": {}}, "weather"),
    ],
)
def test_bad_values_are_validation_errors_naming_the_key(data, key):
    with pytest.raises(ValidationError, match=key):
        MapRealismConfig.model_validate(data)


def test_field_look_tiles_match_the_whole(smoke):
    # crowns displaced by relief and long low-sun shadows must not be cut where the map's tiles meet
    look = CaptureLook(sun_azimuth_deg=230.0, sun_elevation_deg=30.0, texture_tag=SATELLITE_TEXTURE_TAG,
                       relief_shift=(0.35, 0.2))
    tall = int(np.argmax(smoke.objects.crown_center_height_m))
    c = MapCanvas.around(smoke.objects.xy_map_m[tall], (240, 160), 0.2)
    whole = render_orthophoto(smoke, c, look).astype(int)
    tiled = np.concatenate(
        [render_orthophoto(smoke, c.sub_canvas(0, 0, 100, 160), look),
         render_orthophoto(smoke, c.sub_canvas(100, 0, 140, 160), look)],
        axis=1,
    ).astype(int)
    diff = np.abs(whole - tiled)
    assert diff.max() <= 2 and (diff == 0).mean() > 0.999


def test_simulated_source_gives_the_localizer_the_planned_route_not_the_trail(tmp_path):
    from testbed.sources import SimulatedSource

    scenario_file = tmp_path / "s.toml"
    smoke_toml = (Path(__file__).resolve().parents[1] / "scenes" / "smoke.toml").read_text()
    scenario_file.write_text(smoke_toml + "\n[realism.georegistration]\nenabled = false\n")
    source = SimulatedSource(load_scenario(scenario_file))
    sat, route = source.map_prior()
    world = source.world
    np.testing.assert_array_equal(route, world.prior_route_xy_map_m)
    d = cKDTree(world.route_xy_map_m).query(route)[0]
    # digitised by hand: off the centreline, but within the clicking error (3 std) plus the chord's sagitta
    assert 0.1 < np.sqrt(np.mean(d**2)) and d.max() < world.scenario.realism.map_realism.route.max_lateral_error_m + 0.5
    assert source.describe()["prior_errors"]["route_offset_max_m"] == pytest.approx(d.max(), abs=1e-3)
    assert "map_offset_rms_m" not in source.describe()["prior_errors"]  # the map is registered exactly here
