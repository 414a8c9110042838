"""LidarSensor: geometry against the World as an oracle, rolling timestamps, misses, noise, determinism."""

from __future__ import annotations

import numpy as np
import pytest
from lidar_reference import reference_cast

from sim.scenario import LidarConfig, Scenario
from sim.sensors.lidar import (
    HIT_FOLIAGE,
    HIT_NONE,
    HIT_ROCK,
    HIT_TERRAIN,
    HIT_TRUNK,
    LidarSensor,
    beam_elevations_rad,
    range_image,
)
from sim.sensors.lidar_terrain import TerrainBound, no_bound
from sim.world.ground_cover import GROUND_VEGETATION_H_K, GroundVegetation
from sim.world.model import LandCover, ObjectKind, Objects, World
from simimap.geo import GeoFrame, MapCanvas


def _empty_objects() -> Objects:
    z = np.zeros(0)
    return Objects(np.zeros(0, np.uint8), np.zeros((0, 2)), z, z, z, z, z, z)


def synthetic_world(
    n: int = 240, m_per_px: float = 0.5, objects: Objects | None = None, seed: int = 0
) -> World:
    """A hilly, rough square world of n x n cells centred on the map origin."""
    rng = np.random.default_rng(seed)
    canvas = MapCanvas(-n * m_per_px / 2, n * m_per_px / 2, m_per_px, n, n)
    xs, ys = canvas.pixel_centers_map_m()
    X, Y = np.meshgrid(xs, ys)
    H = 3.0 * np.sin(X / 17.0) * np.cos(Y / 23.0) + 0.04 * rng.standard_normal(X.shape) + 100.0
    return World(
        Scenario(name="synthetic"), GeoFrame.from_lonlat(105.9, 38.6, 32648), canvas, H.astype(np.float32),
        np.zeros((2, 2)), (), objects if objects is not None else _empty_objects(),
    )


def objects_on(world: World, specs: list[tuple]) -> World:
    """A copy of world with objects (kind, x, y, trunk_r, trunk_h, crown_c, crown_r, crown_hh) on it."""
    a = np.array([s[1:] for s in specs], dtype=np.float64)
    xy = a[:, :2]
    obj = Objects(
        np.array([s[0] for s in specs], np.uint8), xy, world.height_at(xy),
        a[:, 2], a[:, 3], a[:, 4], a[:, 5], a[:, 6],
    )
    return World(world.scenario, world.geo, world.canvas, world.height_m, world.route_xy_map_m, (), obj)


def column_poses(world: World, C: int, speed_m_s: float = 0.0, yaw_rate: float = 0.0, period_s: float = 0.1):
    """(C,4,4) poses of a LiDAR 1.9 m above the ground at the origin, moving along +x while yawing."""
    t = np.arange(C) * period_s / C
    T = np.tile(np.eye(4), (C, 1, 1))
    yaw = yaw_rate * t
    T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = np.cos(yaw), -np.sin(yaw), np.sin(yaw), np.cos(yaw)
    T[:, 0, 3] = speed_m_s * t
    T[:, 2, 3] = world.height_at(T[:, :2, 3]) + 1.9
    return T, t + 5.0


def roll_pitch(roll_deg: float, pitch_deg: float) -> np.ndarray:
    """(3,3) rotation Rx(roll) @ Ry(pitch): a vehicle's tilt."""
    roll, pitch = np.deg2rad(roll_deg), np.deg2rad(pitch_deg)
    Rx = np.array([[1, 0, 0], [0, np.cos(roll), -np.sin(roll)], [0, np.sin(roll), np.cos(roll)]])
    Ry = np.array([[np.cos(pitch), 0, np.sin(pitch)], [0, 1, 0], [-np.sin(pitch), 0, np.cos(pitch)]])
    return Rx @ Ry


def to_map(scan, T_cols: np.ndarray, t_cols: np.ndarray) -> np.ndarray:
    """Transform each point with its own column's pose (found from its timestamp)."""
    j = np.searchsorted(t_cols, scan.t_point_s)
    assert np.all(t_cols[j] == scan.t_point_s)
    R, p = T_cols[j, :3, :3], T_cols[j, :3, 3]
    return np.einsum("nij,nj->ni", R, scan.points_lidar_m) + p


# bare ground (no grass layer): these tests check the heightfield geometry; the layer has tests of its own
CFG = LidarConfig(beams=32, azimuth_steps=256, dropout=0.0, ground_vegetation=False)


def test_terrain_points_lie_on_the_ground_within_noise_while_moving():
    w = synthetic_world()
    s = LidarSensor(w, CFG, np.eye(4))
    T, t = column_poses(w, CFG.azimuth_steps, speed_m_s=8.0, yaw_rate=0.5)
    scan = s.scan(T, t, np.random.default_rng(1))
    assert len(scan.ring) > 1000
    p = to_map(scan, T, t)
    dz = p[:, 2] - w.height_at(p[:, :2])
    # A vertical offset of the true surface point: range noise (3 cm) projects onto z by at most its size.
    assert np.abs(dz).max() < 5 * CFG.range_noise_std_m
    r = np.linalg.norm(scan.points_lidar_m, axis=1)
    assert r.min() >= CFG.min_range_m and r.max() <= CFG.max_range_m


def test_exact_cast_hits_terrain_precisely_and_misses_the_sky():
    w = synthetic_world()
    s = LidarSensor(w, CFG, np.eye(4))
    T, _ = column_poses(w, CFG.azimuth_steps)
    rng_m, kind, _ = s.cast(T)
    el = beam_elevations_rad(CFG)
    assert np.all(kind[:, el > np.deg2rad(10)] == HIT_NONE)  # 3 m hills cannot be seen 10 deg up
    assert np.all(np.isinf(rng_m[kind == HIT_NONE]))
    C, B = kind.shape
    az = 2 * np.pi * np.arange(C) / C
    d = np.stack([np.cos(az)[:, None] * np.cos(el), np.sin(az)[:, None] * np.cos(el),
                  np.broadcast_to(np.sin(el), (C, B))], -1)
    hit = kind == HIT_TERRAIN
    p = T[0, :3, 3] + d[hit] * rng_m[hit][:, None]
    assert np.abs(p[:, 2] - w.height_at(p[:, :2])).max() < 2e-3


def test_tilted_lidar_on_a_rolling_pitching_vehicle_still_lies_on_the_ground():
    w = synthetic_world()
    s = LidarSensor(w, CFG, np.eye(4))
    T, t = column_poses(w, CFG.azimuth_steps, speed_m_s=4.0, yaw_rate=0.3)
    tilt = roll_pitch(9.0, -6.0)
    T[:, :3, :3] = T[:, :3, :3] @ tilt
    scan = LidarSensor(w, CFG.model_copy(update={"range_noise_std_m": 0.0}), np.eye(4)).scan(
        T, t, np.random.default_rng(0))
    p = to_map(scan, T, t)
    assert len(p) > 1000
    assert np.abs(p[:, 2] - w.height_at(p[:, :2])).max() < 2e-3
    # Occlusion against a brute-force march (5 cm steps) along every beam of every 4th column.
    rng_m, kind, _ = s.cast(T)
    el = beam_elevations_rad(CFG)
    az = 2 * np.pi * np.arange(CFG.azimuth_steps) / CFG.azimuth_steps
    ss = np.arange(0.0, CFG.max_range_m, 0.05)
    for j in range(0, CFG.azimuth_steps, 4):
        d = T[j, :3, :3] @ np.stack([np.cos(el) * np.cos(az[j]), np.cos(el) * np.sin(az[j]), np.sin(el)])
        q = T[j, :3, 3][:, None, None] + d[:, :, None] * ss  # (3, B, S)
        depth = w.height_at(np.moveaxis(q[:2], 0, -1)) - q[2]
        before = ss[None, :] < np.minimum(rng_m[j], CFG.max_range_m)[:, None] - 0.05
        # No sample of any beam is underground before its return, except where a beam grazes a crest by less
        # than 1 cm (the section is sampled every 0.25 m; such grazes are far below the range noise).
        assert np.all((depth < 0.01) | ~before), j
        assert (depth[before] > 0).mean() < 0.002


def test_misses_beyond_max_range_are_absent_never_zero():
    w = synthetic_world()
    cfg = CFG.model_copy(update={"max_range_m": 20.0})
    s = LidarSensor(w, cfg, np.eye(4))
    T, t = column_poses(w, cfg.azimuth_steps)
    scan = s.scan(T, t, np.random.default_rng(0))
    r = np.linalg.norm(scan.points_lidar_m, axis=1)
    assert r.max() <= 20.0 and r.min() >= cfg.min_range_m
    full = s.scan(T, t, np.random.default_rng(0))
    assert len(full.ring) < cfg.beams * cfg.azimuth_steps  # the sky is absent
    assert not np.any(np.all(scan.points_lidar_m == 0, axis=1))


def test_timestamps_span_one_revolution_and_follow_columns():
    w = synthetic_world()
    s = LidarSensor(w, CFG, np.eye(4))
    T, t = column_poses(w, CFG.azimuth_steps, speed_m_s=5.0)
    scan = s.scan(T, t, np.random.default_rng(0))
    assert scan.t_s == t[-1]
    span = scan.t_point_s.max() - scan.t_point_s.min()
    assert 0.95 / CFG.rate_hz < span <= 1.0 / CFG.rate_hz
    assert np.all(np.diff(scan.t_point_s) >= 0)
    assert scan.ring.dtype == np.uint16 and scan.ring.max() < CFG.beams
    # The azimuth of every point in its own frame is its column's azimuth.
    j = np.searchsorted(t, scan.t_point_s)
    az = np.arctan2(scan.points_lidar_m[:, 1], scan.points_lidar_m[:, 0]) % (2 * np.pi)
    err = np.angle(np.exp(1j * (az - 2 * np.pi * j / CFG.azimuth_steps)))
    assert np.abs(err).max() < 1e-9


def test_rolling_scan_is_motion_distorted_like_a_real_one():
    """Points of the first and last columns, which look the same way, are cast from poses 1 m apart."""
    w = synthetic_world()
    s = LidarSensor(w, CFG, np.eye(4))
    T, t = column_poses(w, CFG.azimuth_steps, speed_m_s=10.0)
    scan = s.scan(T, t, np.random.default_rng(0))
    p = to_map(scan, T, t)
    assert np.abs(p[:, 2] - w.height_at(p[:, :2])).max() < 0.15
    # Treating the scan as taken from the last pose (no deskew) misplaces points by up to 1 m.
    p_naive = scan.points_lidar_m @ T[-1, :3, :3].T + T[-1, :3, 3]
    assert np.abs(p_naive[:, 0] - p[:, 0]).max() > 0.9


def test_object_hits_lie_on_object_surfaces():
    w = synthetic_world()
    w = objects_on(w, [
        (ObjectKind.TREE, 8.0, 0.0, 0.3, 4.0, 6.0, 2.0, 2.5),
        (ObjectKind.ROCK, 0.0, 7.0, 0.0, 0.0, 0.4, 1.2, 0.8),
        (ObjectKind.TREE, -9.0, -3.0, 0.25, 3.0, 5.0, 2.5, 2.5),
    ])
    cfg = LidarConfig(beams=64, azimuth_steps=512, dropout=0.0, range_noise_std_m=0.0)
    s = LidarSensor(w, cfg, np.eye(4), crown_extinction_per_m=0.0)  # solid crowns: exact surface check
    T, t = column_poses(w, cfg.azimuth_steps)
    rng_m, kind, obj = s.cast(T)
    o = w.objects
    el = beam_elevations_rad(cfg)
    C, B = kind.shape
    az = 2 * np.pi * np.arange(C) / C
    d = np.stack([np.cos(az)[:, None] * np.cos(el), np.sin(az)[:, None] * np.cos(el),
                  np.broadcast_to(np.sin(el), (C, B))], -1)
    p = T[0, :3, 3] + d * np.where(np.isfinite(rng_m), rng_m, 0)[..., None]
    trunk = kind == HIT_TRUNK
    assert trunk.sum() > 20
    k = obj[trunk]
    radial = np.hypot(*(p[trunk][:, :2] - o.xy_map_m[k]).T)
    assert np.abs(radial - o.trunk_radius_m[k]).max() < 1e-6
    for hk in (HIT_ROCK, HIT_FOLIAGE):
        sel = kind == hk
        assert sel.sum() > 20
        k = obj[sel]
        q = (p[sel] - np.column_stack([o.xy_map_m[k], o.ground_z_m[k] + o.crown_center_height_m[k]]))
        q /= np.column_stack([o.crown_radius_m[k], o.crown_radius_m[k], o.crown_half_height_m[k]])
        assert np.abs(np.linalg.norm(q, axis=1) - 1.0).max() < 1e-6
    # Objects occlude the terrain behind them: no terrain return along the rock's column beyond it.
    assert np.all(kind[obj == 1] == HIT_ROCK)


def test_crowns_are_porous_beer_lambert():
    """Beams through a crown return inside it at exponential depths; exp(-k*chord) of them pass."""
    w = synthetic_world()
    w = objects_on(w, [(ObjectKind.TREE, 10.0, 0.0, 0.0, 0.0, 1.9, 4.0, 4.0)])  # crown at sensor height
    cfg = LidarConfig(beams=64, azimuth_steps=2048, dropout=0.0, range_noise_std_m=0.0,
                      vertical_fov_deg=(-1.0, 1.0))
    k_ext = 0.4
    s = LidarSensor(w, cfg, np.eye(4), crown_extinction_per_m=k_ext)
    T, t = column_poses(w, cfg.azimuth_steps)
    T[:, 2, 3] = w.height_at(np.zeros(2)) + 1.9 - 0.0  # one origin for every column
    T[:, 2, 3] = w.objects.ground_z_m[0] + 1.9
    T[:, :2, 3] = 0.0
    # Beams through the crown's centre line: azimuth ~0, chord ~8 m; many independent draws via many scans.
    depths, passed, n = [], 0, 0
    for i in range(40):
        r, kind, _ = s.cast(T, foliage_seed=i)
        cols = np.r_[0:4, cfg.azimuth_steps - 4 : cfg.azimuth_steps]
        for c in cols:
            for b in range(cfg.beams):
                n += 1
                if kind[c, b] == HIT_FOLIAGE:
                    depths.append(r[c, b] - 6.0)
                else:
                    passed += 1
    depths = np.array(depths)
    # Truncated exponential on [0, 8]: the pass-through fraction is exp(-k * 8) = 4 %.
    assert abs(passed / n - np.exp(-k_ext * 8.0)) < 0.02
    expected_mean = 1 / k_ext - 8.0 * np.exp(-k_ext * 8) / (1 - np.exp(-k_ext * 8))
    assert abs(depths.mean() - expected_mean) < 0.15
    assert depths.min() >= -0.05 and depths.max() <= 8.05


def test_same_seed_same_scan_and_dropout_rate():
    w = objects_on(synthetic_world(), [(ObjectKind.TREE, 6.0, 2.0, 0.3, 4.0, 5.0, 2.0, 2.0)])
    cfg = LidarConfig(beams=32, azimuth_steps=256, dropout=0.1)
    s = LidarSensor(w, cfg, np.eye(4))
    T, t = column_poses(w, cfg.azimuth_steps, speed_m_s=3.0)
    a = s.scan(T, t, np.random.default_rng(42))
    b = s.scan(T, t, np.random.default_rng(42))
    c = s.scan(T, t, np.random.default_rng(43))
    assert np.array_equal(a.points_lidar_m, b.points_lidar_m) and np.array_equal(a.ring, b.ring)
    assert not (len(a.ring) == len(c.ring) and np.array_equal(a.points_lidar_m, c.points_lidar_m))
    exact = LidarSensor(w, cfg.model_copy(update={"dropout": 0.0}), np.eye(4))
    exact = exact.scan(T, t, np.random.default_rng(42))
    assert abs(len(a.ring) / len(exact.ring) - 0.9) < 0.02


def test_range_noise_std_matches_config():
    w = synthetic_world()
    cfg = LidarConfig(beams=32, azimuth_steps=256, dropout=0.0, range_noise_std_m=0.05, ground_vegetation=False)
    s = LidarSensor(w, cfg, np.eye(4))
    T, t = column_poses(w, cfg.azimuth_steps)
    scan = s.scan(T, t, np.random.default_rng(3))
    true_r, kind, _ = s.cast(T, foliage_seed=0)
    img, valid = range_image(scan, s.model)
    truth = true_r.T  # (B, C)
    err = img[valid].astype(np.float64) - truth[valid]
    assert abs(err.std() - 0.05) < 0.005 and abs(err.mean()) < 0.005


def test_range_image_layout():
    w = synthetic_world()
    s = LidarSensor(w, CFG, np.eye(4))
    T, t = column_poses(w, CFG.azimuth_steps)
    scan = s.scan(T, t, np.random.default_rng(0))
    img, valid = range_image(scan, s.model)
    assert img.shape == (CFG.beams, CFG.azimuth_steps) and valid.sum() == len(scan.ring)
    assert np.all(img[~valid] == 0)


def test_bad_inputs_are_rejected_with_clear_errors():
    w = synthetic_world()
    s = LidarSensor(w, CFG, np.eye(4))
    T, t = column_poses(w, CFG.azimuth_steps)
    with pytest.raises(ValueError, match="one pose per column"):
        s.scan(T[:10], t, np.random.default_rng(0))
    with pytest.raises(ValueError, match="one time per column"):
        s.scan(T, t[:10], np.random.default_rng(0))
    with pytest.raises(ValueError, match="non-decreasing"):
        s.scan(T, t[::-1], np.random.default_rng(0))
    with pytest.raises(ValueError, match="4,4"):
        LidarSensor(w, CFG, np.eye(3))


def test_model_reports_calibration():
    w = synthetic_world()
    T_bl = np.eye(4)
    T_bl[2, 3] = 1.9
    m = LidarSensor(w, CFG, T_bl).model
    assert m.beams == CFG.beams and m.azimuth_steps == CFG.azimuth_steps and m.max_range_m == CFG.max_range_m
    assert np.array_equal(m.T_base_lidar, T_bl)


def test_fast_object_pass_matches_the_per_ray_reference_exactly():
    """Many random trees, bushes and rocks, a tilted moving LiDAR: the per-column pass equals the DDA."""
    rng = np.random.default_rng(11)
    w = synthetic_world()
    specs = []
    for _ in range(400):
        kind = int(rng.integers(0, 3))
        x, y = rng.uniform(-55, 55, 2)
        if kind == ObjectKind.TREE:
            h = rng.uniform(3, 10)
            specs.append((kind, x, y, rng.uniform(0.1, 0.4), h, h,
                          rng.uniform(1, 3.5), rng.uniform(1.5, 4.5)))
        elif kind == ObjectKind.BUSH:
            specs.append((kind, x, y, 0.0, 0.0, 0.5, rng.uniform(0.5, 1.5), rng.uniform(0.4, 1.0)))
        else:
            specs.append((kind, x, y, 0.0, 0.0, 0.1, rng.uniform(0.3, 1.2), rng.uniform(0.2, 0.6)))
    w = objects_on(w, specs)
    cfg = LidarConfig(beams=64, azimuth_steps=512)
    s = LidarSensor(w, cfg, np.eye(4))
    T, _ = column_poses(w, cfg.azimuth_steps, speed_m_s=6.0, yaw_rate=0.4)
    tilt = roll_pitch(7.0, 4.0)
    for TT in (T, T @ np.block([[tilt, np.zeros((3, 1))], [np.zeros((1, 3)), np.ones((1, 1))]])):
        r1, k1, o1 = s.cast(TT, foliage_seed=9)
        r2, k2, o2 = reference_cast(s, TT, foliage_seed=9)
        assert {HIT_TRUNK, HIT_FOLIAGE, HIT_ROCK} <= set(np.unique(k1).tolist())
        assert np.array_equal(k1, k2) and np.array_equal(o1, o2)
        assert np.array_equal(r1, r2)


def test_the_terrain_walk_ends_early_without_changing_a_return():
    """Tilted, moving poses over hills wider than the range: the bounded walk gives what the whole walk gives, bit
    for bit, and the bound is really consulted (a bound that wrongly says the far terrain is low loses the far
    returns and only those)."""
    w = synthetic_world(n=480)  # 240 m square: the 100 m walks stay on the grid
    cfg = LidarConfig(beams=64, azimuth_steps=512, ground_vegetation=False)
    s = LidarSensor(w, cfg, np.eye(4))
    T, t = column_poses(w, cfg.azimuth_steps, speed_m_s=6.0, yaw_rate=0.4)
    tilt = roll_pitch(4.0, -3.0)
    bound = s._terrain_bound
    whole = []
    for TT in (T, T @ np.block([[tilt, np.zeros((3, 1))], [np.zeros((1, 3)), np.ones((1, 1))]])):
        r1, k1, _ = s.cast(TT, t_cols_s=t)
        s._terrain_bound = no_bound()
        whole.append(s.cast(TT, t_cols_s=t))
        s._terrain_bound = bound
        assert np.array_equal(k1, whole[-1][1]) and np.array_equal(r1, whole[-1][0])
        assert (k1 == HIT_TERRAIN).mean() > 0.3 and np.isfinite(r1[k1 == HIT_TERRAIN]).all()
    # a lying bound: terrain far below everywhere beyond 40 m of the origin
    nb_r, nb_c = bound.zmax.shape
    rows, cols = np.mgrid[0:nb_r, 0:nb_c]
    side_m = bound.block * w.canvas.m_per_px
    cx, cy = w.canvas.x_min_m + (cols + 0.5) * side_m, w.canvas.y_max_m - (rows + 0.5) * side_m
    zmax = np.where(np.hypot(cx, cy) > 40.0, -1e9, bound.zmax)
    s._terrain_bound = TerrainBound(zmax, bound.block, bound.reach_m)
    r3, k3, _ = s.cast(T, t_cols_s=t)
    r2, k2, _ = whole[0]
    hit, hit3 = k2 == HIT_TERRAIN, k3 == HIT_TERRAIN
    assert np.array_equal(r3[hit3], r2[hit3])  # what it keeps is the whole walk's
    assert np.all(hit3[hit & (r2 < 20.0)])  # near returns stay
    lost = hit & ~hit3
    assert lost.sum() > 100 and r2[lost].min() > 20.0  # far ones are lost: the walk stopped there


def _west_grass_layer():
    """The synthetic world with a 0.3 m grass layer on its west half (x < 0), a noise-free LiDAR config with the
    layer on, and the column poses of one revolution: (world, layer, cfg, T_map_lidar_cols, t_cols_s)."""
    w = synthetic_world()
    h = np.zeros(w.canvas.shape)
    xs, _ = w.canvas.pixel_centers_map_m()
    h[:, xs < 0] = 0.3
    veg = GroundVegetation(w.canvas, h, np.where(h > 0, 2.8, 0.0))
    cfg = LidarConfig(beams=32, azimuth_steps=256, dropout=0.0, range_noise_std_m=0.0, ground_vegetation=True)
    return (w, veg, cfg, *column_poses(w, cfg.azimuth_steps))


def test_ground_vegetation_returns_lie_in_the_layer_and_bare_ground_is_unchanged():
    """With a 0.3 m grass layer on the west half (x < 0) of the world and bare ground on the east half, a terrain
    return in the west comes from inside the layer: nearer than the ground hit, at most 0.3 m above the terrain
    under the return itself (never floating above the grass, however flat the beam), most of them above the
    ground; in the east exactly from where it came without the layer."""
    w, veg, cfg, T, t = _west_grass_layer()
    plain = LidarSensor(w, cfg.model_copy(update={"ground_vegetation": False}), np.eye(4))
    s_bare = plain.scan(T, t, np.random.default_rng(1))
    s_veg = LidarSensor(w, cfg, np.eye(4), vegetation=veg).scan(T, t, np.random.default_rng(1))
    assert s_veg.points_lidar_m.shape == s_bare.points_lidar_m.shape  # the same rays return, in the same order
    bare, leafy = to_map(s_bare, T, t), to_map(s_veg, T, t)
    r_bare = np.linalg.norm(s_bare.points_lidar_m, axis=1)
    shorter = r_bare - np.linalg.norm(s_veg.points_lidar_m, axis=1)
    above_terrain_m = leafy[:, 2] - w.height_at(leafy[:, :2])
    west, east = (bare[:, 0] < -1.0) & (leafy[:, 0] < -1.0), bare[:, 0] > 0.5
    assert west.sum() > 500 and east.sum() > 500
    assert shorter[west].min() > -1e-9
    assert above_terrain_m[west].min() > -1e-6 and above_terrain_m[west].max() < 0.3 + 0.01
    assert np.mean(shorter[west] > 0.05) > 0.5 and np.mean(above_terrain_m[west] > 0.05) > 0.5
    np.testing.assert_allclose(shorter[east], 0.0, atol=1e-9)
    with pytest.raises(ValueError, match="extinction"):
        GroundVegetation(w.canvas, veg.height_m, np.zeros_like(veg.height_m))


def test_a_beam_rising_onto_a_grassy_hillside_crosses_the_layer_only_near_the_slope():
    """A beam rising 5 deg onto a 20 deg upslope 30 m away meets its 0.3 m grass only over h n_z / (-d . n) ~ 1.1 m
    before the ground (the layer over the slope, not the flat-ground h / sin(descent), which has no meaning for a
    rising beam and would put the return anywhere along the ray, even at the sensor)."""
    canvas = MapCanvas(-50.0, 50.0, 1.0, 100, 100)
    veg = GroundVegetation(canvas, np.full(canvas.shape, 0.3), np.full(canvas.shape, 2.8))
    el, slope = np.deg2rad(5.0), np.deg2rad(20.0)
    d = np.array([[np.cos(el), 0.0, np.sin(el)]])
    hit = 30.0 * d[0]
    n = np.array([[-np.sin(slope), 0.0, np.cos(slope)]])  # ground rising toward +x

    def plane(xy):
        return hit[2] + np.tan(slope) * (xy[:, 0] - hit[0])

    r = veg.apply(np.full(1000, 30.0), np.zeros((1000, 3)), np.repeat(d, 1000, 0), plane, np.random.default_rng(0))
    in_layer = 0.3 * np.cos(slope) / -(d @ n.T).item()
    assert 1.0 < in_layer < 1.6
    assert r.min() >= 30.0 - in_layer - 1e-9 and r.max() <= 30.0
    assert np.mean(r < 30.0) > 0.9  # most beams do return from the grass


def test_a_beam_grazing_a_crest_returns_from_the_grass_near_its_hit_not_at_the_sensor():
    """A level beam from 1 m over flat ground that meets a hill 30 m away: its ground hit's tangent-plane slab
    (h n_z / (-d . n) with a near-zero incidence) would be longer than the range and put the return at the
    sensor; the layer over the real terrain is met only where the ray is within 0.3 m of the hill."""
    canvas = MapCanvas(-50.0, 50.0, 1.0, 100, 100)
    veg = GroundVegetation(canvas, np.full(canvas.shape, 0.3), np.full(canvas.shape, 2.8))

    def hill(xy):  # flat at z = 0, rising as a parabola from x = 25 m; the level beam at z = 1 m hits it at 30 m
        return np.where(xy[:, 0] > 25.0, (xy[:, 0] - 25.0) ** 2 / 25.0, 0.0)

    d = np.array([[1.0, 0.0, 0.0]])
    r = veg.apply(np.full(1000, 30.0), np.full((1000, 3), [0.0, 0.0, 1.0]), np.repeat(d, 1000, 0), hill,
                  np.random.default_rng(0))
    entry = 25.0 + np.sqrt(0.7 * 25.0)  # where the hill is 0.3 m under the beam
    assert r.min() >= entry - 0.01 and r.max() <= 30.0
    assert np.mean(r < 30.0) > 0.8  # 1 - exp(-2.8 * 0.82 m in the layer) = 0.9 of them return from the grass


def test_ground_vegetation_of_a_generated_world_follows_its_land_cover():
    from sim.scenario import load_scenario
    from sim.world.generate import generate_world
    from sim.world.landcover import landcover_raster

    world = generate_world(load_scenario("smoke"))
    veg = GroundVegetation.of_world(world)
    cls = landcover_raster(world, veg.canvas)
    for cover, (h_m, k_per_m) in GROUND_VEGETATION_H_K.items():
        assert np.all(veg.height_m[cls == cover] == np.float32(h_m))
        assert np.all(veg.extinction_per_m[cls == cover] == np.float32(k_per_m))
    assert np.all(veg.height_m[cls == LandCover.TRAIL] == 0.0)
