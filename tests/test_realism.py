"""The [realism] profile (sim/realism/): each effect changes what it should and nothing else; the ideal profile
reproduces the testbed as it was before realism, bit for bit; bad values are one-line errors naming the key."""

from __future__ import annotations

import hashlib
import os

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

os.environ.setdefault("MUJOCO_GL", "egl")

from sim.realism.calibration import Calibration, residual_transform  # noqa: E402
from sim.realism.camera import CameraFormation, bayer_mosaic  # noqa: E402
from sim.realism.config import CalibrationEffects, CameraEffects, ImuEffects, Profile, RealismConfig  # noqa: E402
from sim.realism.imu import G_M_S2, ImuSystematics  # noqa: E402
from sim.scenario import LidarConfig, ScenarioError, load_scenario, validate_scenario  # noqa: E402
from simimap.types import CameraImage, CameraModel, ImuSamples, Modality  # noqa: E402

# SHA-256 over smoke's first 50 frames (`frames_digest` below), computed on 780f88c (main before realism) with
# `Simulation(load_scenario("smoke"))`, OMP_NUM_THREADS=1 NUMBA_NUM_THREADS=1; twice, the same digest. Recomputed
# the same way on 780f88c in session 8 with the libraries of constraints.txt (mujoco 4.2.0, numba 0.68.1, numpy
# 2.4.6): the digest of session 4's libraries (bbcddaa6...) is not theirs; the ideal profile gives this one.
# The camera pixels are hashed apart since the render tiles are streamed into mesh slots (issue 15): a tile's
# vertices are stored in the slot mesh's frame, not in its own, and their float32 rounding moves 0.05 % of a
# smoke image's pixels by more than 2 grey levels (mean 0.003; measured against the commit before it). So the
# digest without pixels is 780f88c's (recomputed there with `pixels=False`: the same sensors, clocks and truth),
# and the pixels' digest is pinned from the slot commit on (computed there, as above).
SMOKE_50_FRAMES_NO_PIXELS_SHA256 = "fcbf4147f1804b7dbf898ad0383515c37f5fa59aec314f52c964a9324b814381"
SMOKE_50_FRAMES_SHA256 = "bbc4148bda77cde45ceff30cae7b6e6919ced2ec6941146c17e8d859fd040b26"


def _feed(h, a) -> None:
    a = np.ascontiguousarray(np.asarray(a))
    h.update(f"{a.dtype.str}{a.shape}".encode())
    h.update(a.tobytes())


def frames_digest(sim, n_frames: int, pixels: bool = True) -> str:
    """SHA-256 over the rig and n frames, in this order: rig (T_base_lidar, T_base_imu, then per camera: name, K,
    T_base_cam); per frame: [index, t_s]; scan t_s, points, t_point_s, ring; per image: camera name, t_s,
    pixels; IMU t_s, gyro, accel; GNSS [t_s, lat, lon, alt, yaw, std] or b"no-gnss"; truth t_s, T_map_base,
    v_map. Each array is hashed with its dtype and shape; pixels=False leaves the images' pixels out."""
    h = hashlib.sha256()
    rig = sim.rig
    _feed(h, rig.lidar.T_base_lidar)
    _feed(h, rig.T_base_imu)
    for c in rig.cameras:
        h.update(c.name.encode())
        _feed(h, c.K)
        _feed(h, c.T_base_cam)
    for _ in range(n_frames):
        f = sim.step_frame()
        _feed(h, np.array([f.index, f.t_s]))
        s = f.scan
        _feed(h, np.array([s.t_s]))
        _feed(h, s.points_lidar_m)
        _feed(h, s.t_point_s)
        _feed(h, s.ring)
        for im in f.images:
            h.update(im.camera.encode())
            _feed(h, np.array([im.t_s]))
            if pixels:
                _feed(h, im.pixels)
        _feed(h, f.imu.t_s)
        _feed(h, f.imu.gyro_rad_s)
        _feed(h, f.imu.accel_m_s2)
        if f.gnss is None:
            h.update(b"no-gnss")
        else:
            g = f.gnss
            _feed(h, np.array([g.t_s, g.lat_deg, g.lon_deg, g.alt_m, g.yaw_enu_rad, g.horizontal_std_m]))
        _feed(h, np.array([f.truth.t_s]))
        _feed(h, f.truth.T_map_base)
        _feed(h, f.truth.v_map_m_s)
    return h.hexdigest()


def _ideal(**keys):
    """Smoke, ideal profile, plus dotted realism keys (e.g. clocks__lidar_imu_time_offset_s=0.003)."""
    over = {"realism.profile": "ideal"}
    over.update({"realism." + k.replace("__", "."): v for k, v in keys.items()})
    return load_scenario("smoke").with_overrides(**over)


def _small(sc, cameras: bool = False):
    """A cheap copy: small LiDAR, no range noise or dropout (exact comparisons), cameras as asked."""
    return sc.with_overrides(**{
        "sensors.cameras_enabled": cameras, "sensors.lidar.beams": 32, "sensors.lidar.azimuth_steps": 256,
        "sensors.lidar.range_noise_std_m": 0.0, "sensors.lidar.dropout": 0.0,
        "sensors.camera.width_px": 80, "sensors.camera.height_px": 50})


@pytest.fixture(scope="module")
def world():
    from sim.world.generate import generate_world

    return generate_world(load_scenario("smoke"))


def _frames(sc, world, n: int, command=None):
    from sim.simulation import Simulation

    sim = Simulation(sc, world=world, seed=7)
    return sim, [sim.step_frame(command) for _ in range(n)]


# ---- the regression anchor -----------------------------------------------------------------------------------
def test_ideal_profile_reproduces_the_testbed_before_realism():
    from sim.simulation import Simulation

    ideal = load_scenario("smoke").with_overrides(**{"realism.profile": "ideal"})
    assert frames_digest(Simulation(ideal), 50, pixels=False) == SMOKE_50_FRAMES_NO_PIXELS_SHA256
    assert frames_digest(Simulation(ideal), 50) == SMOKE_50_FRAMES_SHA256


# ---- schema ----------------------------------------------------------------------------------------------------
def test_every_packaged_scene_is_field_and_profiles_resolve():
    for name in ("smoke", "default", "paper_5km", "paper_10km"):
        assert load_scenario(name).realism.profile is Profile.FIELD
    field = RealismConfig().resolved()
    assert field.calibration.lidar_imu_rotation_deg == CalibrationEffects.FIELD["lidar_imu_rotation_deg"]
    assert all(v > 0 for v in field.imu.model_dump().values())
    ideal = RealismConfig(profile="ideal")
    assert ideal.is_ideal and not RealismConfig().is_ideal
    one = RealismConfig(profile="ideal", imu=ImuEffects(gyro_scale_factor_error_pct=0.3)).resolved()
    assert one.imu.gyro_scale_factor_error_pct == 0.3 and one.imu.accel_scale_factor_error_pct == 0.0
    off = RealismConfig(clocks={"lidar_imu_time_offset_s": 0.0}).resolved()
    assert off.clocks.lidar_imu_time_offset_s == 0.0 and off.clocks.camera_exposure_s > 0
    # overrides reach every key, and switch the profile of an already loaded scene
    sc = load_scenario("smoke").with_overrides(**{"realism.profile": "ideal", "realism.clocks.camera_exposure_s": 0.01})
    assert sc.realism.resolved().clocks.camera_exposure_s == 0.01
    assert sc.realism.resolved().calibration.lidar_imu_rotation_deg == 0.0


@pytest.mark.parametrize("section, key, value, expect", [
    ("calibration", "beam_range_offset_std_m", -0.01, "greater than or equal to 0"),
    ("clocks", "lidar_imu_time_offset_s", 1.5, "less than or equal to 1"),
    ("imu", "gyro_scale_factor_error_pct", -1.0, "greater than or equal to 0"),
    ("camera", "read_noise_electrons", "a lot", "valid number"),
    ("wind", "wind_speed_m_s", -1.0, "greater than or equal to 0"),
    ("wind", "sway_pct_of_height_per_m_s", 6.0, "less than or equal to 5"),
    ("wind", "speed_m_s", 3.0, "unknown key"),
    ("calibration", "lidar_imu_rotation_rad", 0.1, "unknown key"),
])
def test_bad_values_are_one_line_errors_naming_the_key(section, key, value, expect):
    data = {"name": "x", "realism": {section: {key: value}}}
    with pytest.raises(ScenarioError) as e:
        validate_scenario(data, source="x.toml")
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(f"x.toml: realism.{section}.{key}: ") and expect in msg
    with pytest.raises(ScenarioError, match=r"realism\.profile"):
        validate_scenario({"name": "x", "realism": {"profile": "fieldish"}})


# ---- calibration -------------------------------------------------------------------------------------------------
def test_residual_transform_has_exactly_its_angle_and_length():
    rng = np.random.default_rng(0)
    for deg, m in [(0.2, 0.015), (0.1, 0.0), (0.0, 0.02), (3.0, 0.4)]:
        T = residual_transform(deg, m, rng)
        assert np.degrees(np.linalg.norm(Rotation.from_matrix(T[:3, :3]).as_rotvec())) == pytest.approx(deg, abs=1e-12)
        assert np.linalg.norm(T[:3, 3]) == pytest.approx(m, abs=1e-15)
        assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-14)


def _sim_with_lidar_poses(sc, world, n: int):
    """A simulation stepped n frames, with the column poses its LiDAR was handed each frame (recorded by
    wrapping the real LidarSensor.scan)."""
    from sim.simulation import Simulation

    sim = Simulation(sc, world=world, seed=7)
    poses, scan = [], sim.lidar.scan

    def recording_scan(T_map_lidar_cols, t_cols_s, rng):
        poses.append(np.array(T_map_lidar_cols, copy=True))
        return scan(T_map_lidar_cols, t_cols_s, rng)

    sim.lidar.scan = recording_scan
    return sim, [sim.step_frame() for _ in range(n)], poses


@pytest.mark.parametrize("key, value", [("lidar_imu_rotation_deg", 0.3), ("lidar_imu_translation_m", 0.02)])
def test_lidar_mount_residual_casts_from_the_true_mount_and_the_rig_keeps_the_believed(world, key, value):
    from sim.sensors.lidar import HIT_TERRAIN, range_image

    ideal_sim, ideal_f, ideal_poses = _sim_with_lidar_poses(_small(_ideal()), world, 2)
    sim, field_f, poses = _sim_with_lidar_poses(_small(_ideal(**{f"calibration__{key}": value})), world, 2)
    dT = sim.realism.calibration.T_lidar_lidartrue
    if key == "lidar_imu_rotation_deg":
        angle = np.degrees(np.linalg.norm(Rotation.from_matrix(dT[:3, :3]).as_rotvec()))
        assert angle == pytest.approx(value, abs=1e-12) and np.array_equal(dT[:3, 3], np.zeros(3))
    else:
        assert np.linalg.norm(dT[:3, 3]) == pytest.approx(value, abs=1e-15)
        assert np.array_equal(dT[:3, :3], np.eye(3))
    for T_ideal, T_field, a, f in zip(ideal_poses, poses, ideal_f, field_f, strict=True):
        # the LiDAR fires from the believed mount's poses composed with the residual (the physics is the same)
        assert T_field == pytest.approx(T_ideal @ dT, abs=1e-12)
        r_true, kind, _ = sim.lidar.cast(T_ideal @ dT)
        r_believed, _, _ = sim.lidar.cast(T_ideal)
        img, valid = range_image(f.scan, sim.rig.lidar)
        terrain = valid & (kind.T == HIT_TERRAIN)
        assert terrain.sum() > 1000
        # the reported ranges are those of rays from the true mount, not from the believed one (the residual
        # moves far ground by centimetres)
        # (rays through a crown may stop in it in the scan and not in this cast: its foliage seed differs)
        assert np.mean(np.abs(img[terrain] - r_true.T[terrain]) < 1e-4) > 0.99  # float32 range image
        assert np.percentile(np.abs(img[terrain] - r_believed.T[terrain]), 90) > 5e-3
        # nothing else changes: IMU, GNSS and truth are the ideal run's
        assert np.array_equal(f.imu.gyro_rad_s, a.imu.gyro_rad_s) and np.array_equal(f.imu.t_s, a.imu.t_s)
        assert f.gnss == a.gnss and np.array_equal(f.truth.T_map_base, a.truth.T_map_base)
    # the estimator is told the believed mount
    assert np.array_equal(sim.rig.lidar.T_base_lidar, ideal_sim.rig.lidar.T_base_lidar)


def test_lidar_rotation_residual_tilts_the_cloud_seen_through_the_believed_mount(world):
    """Mapped with the true mount the cloud lies on the ground; mapped with the believed one (what the
    estimator does) far ground sits off it by about range x angle."""
    sim, frames, poses = _sim_with_lidar_poses(_small(_ideal(calibration__lidar_imu_rotation_deg=0.25)), world, 1)
    dT = sim.realism.calibration.T_lidar_lidartrue
    scan = frames[0].scan
    p = scan.points_lidar_m
    C = sim.rig.lidar.azimuth_steps
    col = np.rint(np.arctan2(p[:, 1], p[:, 0]) % (2 * np.pi) * C / (2 * np.pi)).astype(int) % C
    T_believed = poses[0][col] @ np.linalg.inv(dT)  # the believed mount's pose of each point's column
    T_true = poses[0][col]
    on_true = np.einsum("nij,nj->ni", T_true[:, :3, :3], p) + T_true[:, :3, 3]
    on_believed = np.einsum("nij,nj->ni", T_believed[:, :3, :3], p) + T_believed[:, :3, 3]
    dz_true = on_true[:, 2] - world.height_at(on_true[:, :2])
    dz_believed = on_believed[:, 2] - world.height_at(on_believed[:, :2])
    ground = np.abs(dz_true) < 0.05
    assert ground.mean() > 0.5 and np.median(np.abs(dz_true[ground])) < 1e-4
    far = ground & (np.linalg.norm(p, axis=1) > 20.0)
    ratio = np.abs(dz_believed[far]) / np.linalg.norm(p[far], axis=1)
    # a tilt of 0.25 deg about a random axis displaces ground points by at most range x 0.25 deg
    assert np.max(ratio) < np.deg2rad(0.25) * 1.5 and np.percentile(ratio, 90) > np.deg2rad(0.25) * 0.2


def test_beam_elevation_error_casts_at_the_true_elevation_and_reports_the_nominal():
    """Flat ground h below the LiDAR: beam b's range is h / sin(-el_true_b), its point along el_nominal_b."""
    from test_lidar import _empty_objects

    from sim.scenario import Scenario
    from sim.sensors.lidar import LidarSensor, beam_elevations_rad
    from sim.world.model import World
    from simimap.geo import GeoFrame, MapCanvas

    n, m = 200, 0.5
    canvas = MapCanvas(-n * m / 2, n * m / 2, m, n, n)
    world = World(Scenario(name="flat"), GeoFrame.from_lonlat(105.9, 38.6, 32648), canvas,
                  np.full((n, n), 100.0, np.float32), np.zeros((2, 2)), (), _empty_objects())
    cfg = LidarConfig(beams=16, azimuth_steps=64, range_noise_std_m=0.0, dropout=0.0, vertical_fov_deg=(-22.5, -2.5),
                      max_range_m=40.0)
    cal = Calibration.draw(CalibrationEffects(beam_elevation_std_deg=0.05).resolved(Profile.IDEAL), 16, (),
                           np.random.default_rng(3))
    nominal = beam_elevations_rad(cfg)
    true_el = cal.true_elevations_rad(nominal)
    assert np.std(np.degrees(true_el - nominal)) > 0.01
    sensor = LidarSensor(world, cfg, np.eye(4), true_elevations_rad=true_el)
    T = np.tile(np.eye(4), (64, 1, 1))
    T[:, 2, 3] = 102.0
    scan = sensor.scan(T, np.linspace(0, 0.1, 64), np.random.default_rng(0))
    r = np.linalg.norm(scan.points_lidar_m, axis=1)
    ring = scan.ring.astype(int)
    near = 2.0 / np.sin(-true_el[ring]) < 35.0
    assert near.sum() > 200
    assert r[near] == pytest.approx(2.0 / np.sin(-true_el[ring][near]), abs=2e-5)
    el_reported = np.arcsin(scan.points_lidar_m[:, 2] / r)
    assert el_reported == pytest.approx(nominal[ring], abs=1e-12)
    assert CalibrationEffects().resolved(Profile.IDEAL).beam_elevation_std_deg == 0.0
    assert Calibration.draw(CalibrationEffects().resolved(Profile.IDEAL), 16, (), np.random.default_rng(3)
                            ).true_elevations_rad(nominal) is None


def test_beam_range_offsets_move_each_point_by_its_beams_offset(world):
    _, ideal = _frames(_small(_ideal()), world, 2)
    sim, field = _frames(_small(_ideal(calibration__beam_range_offset_std_m=0.03)), world, 2)
    off = sim.realism.calibration.beam_range_offset_m
    assert 0.01 < np.std(off) < 0.06
    for a, b in zip(ideal, field, strict=True):
        assert np.array_equal(a.scan.ring, b.scan.ring) and np.array_equal(a.scan.t_point_s, b.scan.t_point_s)
        ra, rb = np.linalg.norm(a.scan.points_lidar_m, axis=1), np.linalg.norm(b.scan.points_lidar_m, axis=1)
        assert rb - ra == pytest.approx(off[a.scan.ring.astype(int)], abs=1e-9)
        da = a.scan.points_lidar_m / ra[:, None]
        assert b.scan.points_lidar_m / rb[:, None] == pytest.approx(da, abs=1e-12)
        assert np.array_equal(a.imu.gyro_rad_s, b.imu.gyro_rad_s)


def test_camera_mount_residual_renders_from_the_true_mount(world):
    from sim.scenario import Scenario  # noqa: F401 (documentation: the same scenario object)
    from sim.sensors.camera import camera_models

    sc = _small(_ideal(calibration__lidar_camera_rotation_deg=0.2, calibration__lidar_camera_translation_m=0.015,
                       calibration__lidar_imu_rotation_deg=0.3), cameras=True)
    sim, frames = _frames(sc, world, 1)
    believed = {m.name: m.T_base_cam for m in camera_models(sc.sensors.camera)}
    assert {m.name: m.T_base_cam.tobytes() for m in sim.rig.cameras} == {k: v.tobytes() for k, v in believed.items()}
    rd = sim.cameras.sync(sim.data)
    T_map_base = sim.truth.T_map_base
    cal = sim.realism.calibration
    T_bl = sim.rig.lidar.T_base_lidar
    for name, T_bc in believed.items():
        i = sim.cameras._cam_ids[name]
        T_map_cam = np.eye(4)
        T_map_cam[:3, :3] = rd.cam_xmat[i].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0])  # OpenCV axes
        T_map_cam[:3, 3] = rd.cam_xpos[i]
        T_base_cam = np.linalg.inv(T_map_base) @ T_map_cam
        # the camera relative to the true LiDAR is its believed pose relative to the believed LiDAR times E_cam
        T_lidar_cam = np.linalg.inv(cal.T_base_lidar_true(T_bl)) @ T_base_cam
        E = np.linalg.inv(np.linalg.inv(T_bl) @ T_bc) @ T_lidar_cam
        assert E == pytest.approx(cal.T_cam_camtrue[name], abs=1e-6)
        assert np.degrees(np.linalg.norm(Rotation.from_matrix(E[:3, :3]).as_rotvec())) == pytest.approx(0.2, abs=1e-4)
        assert np.linalg.norm(E[:3, 3]) == pytest.approx(0.015, abs=1e-6)


# ---- clocks ------------------------------------------------------------------------------------------------------
def test_time_offset_shifts_the_imu_stream_by_exactly_its_value(world):
    _, ideal = _frames(_small(_ideal()), world, 3)
    _, field = _frames(_small(_ideal(clocks__lidar_imu_time_offset_s=0.004)), world, 3)
    for a, b in zip(ideal, field, strict=True):
        assert b.imu.t_s - a.imu.t_s == pytest.approx(np.full(len(a.imu), 0.004), abs=1e-12)
        assert np.array_equal(a.imu.gyro_rad_s, b.imu.gyro_rad_s) and np.array_equal(a.imu.accel_m_s2,
                                                                                      b.imu.accel_m_s2)
        assert np.array_equal(a.scan.points_lidar_m, b.scan.points_lidar_m) and a.t_s == b.t_s


def test_imu_jitter_is_zero_mean_with_its_std_and_keeps_the_stamps_in_order(world):
    _, ideal = _frames(_small(_ideal()), world, 10)
    _, field = _frames(_small(_ideal(clocks__imu_timestamp_jitter_std_s=0.0005)), world, 10)
    d = np.concatenate([b.imu.t_s - a.imu.t_s for a, b in zip(ideal, field, strict=True)])
    assert len(d) >= 190
    assert abs(np.mean(d)) < 3 * 0.0005 / np.sqrt(len(d)) and np.std(d) == pytest.approx(0.0005, rel=0.15)
    assert np.all(np.abs(d) <= 0.4 / 200 + 1e-12)
    assert np.all(np.diff(np.concatenate([f.imu.t_s for f in field])) > 0)
    assert all(np.array_equal(a.imu.gyro_rad_s, b.imu.gyro_rad_s) for a, b in zip(ideal, field, strict=True))


def test_exposure_keeps_the_camera_stamps_and_shows_a_later_scene(world):
    _, ideal = _frames(_small(_ideal(), cameras=True), world, 4)
    _, field = _frames(_small(_ideal(clocks__camera_exposure_s=0.02), cameras=True), world, 4)
    # the same stamps; an image comes with the frame in which its exposure ended (here the next one)
    stamps = [(im.camera, im.t_s) for f in ideal for im in f.images]
    later = [(im.camera, im.t_s) for f in field for im in f.images]
    assert len(later) >= 18 and later == stamps[:len(later)] and not field[0].images
    # the vehicle accelerates from rest: the images differ, the LiDAR and IMU do not
    a_px = [im.pixels for f in ideal for im in f.images]
    b_px = [im.pixels for f in field for im in f.images]
    assert any(not np.array_equal(a, b) for a, b in zip(a_px, b_px, strict=False))
    assert all(np.array_equal(a.scan.points_lidar_m, b.scan.points_lidar_m) for a, b in zip(ideal, field, strict=True))


# ---- IMU systematics -------------------------------------------------------------------------------------------
def _imu(**keys) -> ImuSystematics:
    return ImuSystematics(ImuEffects(**keys).resolved(Profile.IDEAL), np.random.default_rng(11))


def _samples(n: int = 50) -> ImuSamples:
    rng = np.random.default_rng(5)
    return ImuSamples(np.arange(1, n + 1) * 0.005, rng.normal(0, 0.5, (n, 3)),
                      rng.normal(0, 2.0, (n, 3)) + [0, 0, 9.81])


def test_imu_scale_factor_scales_the_gyro_by_exactly_one_plus_s(world):
    _, ideal = _frames(_small(_ideal()), world, 2)
    sim, field = _frames(_small(_ideal(imu__gyro_scale_factor_error_pct=0.2)), world, 2)
    s = sim.realism.imu.gyro_scale - 1.0
    assert np.abs(s) == pytest.approx(np.full(3, 0.002), abs=1e-15)
    for a, b in zip(ideal, field, strict=True):
        assert b.imu.gyro_rad_s == pytest.approx(a.imu.gyro_rad_s * (1.0 + s), rel=1e-14, abs=1e-18)
        assert np.array_equal(a.imu.accel_m_s2, b.imu.accel_m_s2) and np.array_equal(a.imu.t_s, b.imu.t_s)
    x = _samples()
    y = _imu(accel_scale_factor_error_pct=0.3).apply(x)
    assert np.abs(y.accel_m_s2 / x.accel_m_s2 - 1.0) == pytest.approx(np.full((len(x), 3), 0.003), abs=1e-12)
    assert np.array_equal(y.gyro_rad_s, x.gyro_rad_s)


def test_imu_axis_misalignment_g_sensitivity_and_warm_up_bias():
    x = _samples()
    m = _imu(gyro_axis_misalignment_deg=0.1)
    off = m.M_gyro[~np.eye(3, dtype=bool)]
    assert np.abs(off) == pytest.approx(np.full(6, np.deg2rad(0.1)), abs=1e-15)
    assert m.apply(x).gyro_rad_s == pytest.approx(x.gyro_rad_s @ m.M_gyro.T, abs=1e-15)
    g = _imu(gyro_g_sensitivity_deg_s_per_g=0.01)
    dy = g.apply(x).gyro_rad_s - x.gyro_rad_s
    assert dy == pytest.approx(x.accel_m_s2 * g.g_sensitivity, abs=1e-15)
    assert np.abs(g.g_sensitivity) == pytest.approx(np.full(3, np.deg2rad(0.01) / G_M_S2))
    t = _imu(temperature_rise_k=10.0, temperature_time_constant_s=100.0, gyro_bias_temp_coeff_deg_s_per_k=0.01,
             accel_bias_temp_coeff_mg_per_k=0.5)
    late = ImuSamples(np.array([0.0, 100.0, 1e5]), np.zeros((3, 3)), np.zeros((3, 3)))
    out = t.apply(late)
    dT = np.array([0.0, 10.0 * (1 - np.exp(-1.0)), 10.0])
    assert np.abs(out.gyro_rad_s) == pytest.approx(np.outer(dT, np.full(3, np.deg2rad(0.01))), abs=1e-15)
    assert np.abs(out.accel_m_s2) == pytest.approx(np.outer(dT, np.full(3, 0.5e-3 * G_M_S2)), abs=1e-15)
    # a temperature rise without a coefficient, or nothing at all, leaves the samples untouched
    assert _imu(temperature_rise_k=10.0).apply(x) is x and _imu().apply(x) is x


# ---- cameras -------------------------------------------------------------------------------------------------
def _cam_models():
    K = np.array([[100.0, 0, 159.5], [0, 100.0, 99.5], [0, 0, 1]])
    return (CameraModel("rgb_front", Modality.RGB, 320, 200, K, np.eye(4), 10.0),
            CameraModel("ir_front", Modality.IR, 320, 200, K, np.eye(4), 10.0))


def _grey(t_s: float, v: int = 128):
    return [CameraImage(t_s, "rgb_front", np.full((200, 320, 3), v, np.uint8)),
            CameraImage(t_s, "ir_front", np.full((200, 320, 3), v, np.uint8))]


def _formation(**keys) -> CameraFormation:
    f = CameraFormation(CameraEffects(**keys).resolved(Profile.IDEAL), _cam_models())
    f.reset(np.random.default_rng(2))
    return f


def test_vignetting_darkens_towards_the_corners_by_exactly_its_falloff():
    f = _formation(vignetting_corner_falloff_pct=30.0)
    rgb, ir = f.process(_grey(0.1, 200))
    V = f.vignette("rgb_front")
    assert rgb.pixels == pytest.approx(np.rint(200 * V)[..., None].repeat(3, -1), abs=1)
    assert rgb.pixels[99, 159, 0] == 200 and rgb.pixels[0, 0, 0] == 140  # 200 * (1 - 0.3)
    assert np.array_equal(ir.pixels, _grey(0.1, 200)[1].pixels)
    grey = _grey(0.1)
    assert all(a is b for a, b in zip(_formation().process(grey), grey, strict=True))


def _photosites(px: np.ndarray) -> np.ndarray:
    """The RGGB photosites' own values of a demosaiced (H,W,3) image, borders (OpenCV's extrapolation) cut."""
    return bayer_mosaic(px)[2:-2, 2:-2]


def test_sensor_noise_is_shot_plus_read_noise_per_photosite():
    f = _formation(full_well_electrons=5000.0, read_noise_electrons=20.0)
    rgb, _ = f.process(_grey(0.1, 128))
    x = _photosites(rgb.pixels).astype(float)
    e = 128 / 255 * 5000
    expect_std = np.sqrt(e + 20.0 ** 2) / 5000 * 255
    assert abs(x.mean() - 128) < 0.05 and x.std() == pytest.approx(np.sqrt(expect_std ** 2 + 1 / 12), rel=0.03)
    r = _photosites(_formation(read_noise_electrons=20.0).process(_grey(0.1, 128))[0].pixels).astype(float)
    assert r.std() == pytest.approx(np.sqrt((20.0 / 10000 * 255) ** 2 + 1 / 12), rel=0.05)


def test_the_missing_colours_are_interpolated_from_neighbouring_photosites():
    """Demosaicing: a red pixel's green is the mean of its 4 green neighbours (noise std halved), its blue the
    mean of its 4 diagonal blue ones; on a flat grey the image stays grey on average."""
    f = _formation(full_well_electrons=5000.0)
    px = f.process(_grey(0.1, 128))[0].pixels.astype(float)[2:-2, 2:-2]
    red_sites = px[0::2, 0::2]  # (rows and columns 2.. keep the RGGB phase)
    native = red_sites[..., 0].std()
    assert red_sites[..., 1].std() == pytest.approx(np.sqrt(native ** 2 / 4 + 1 / 12 * 3 / 4), rel=0.1)
    assert red_sites[..., 2].std() == pytest.approx(np.sqrt(native ** 2 / 4 + 1 / 12 * 3 / 4), rel=0.1)
    assert np.abs(px.reshape(-1, 3).mean(axis=0) - 128).max() < 0.05
    # a colour edge fringes: beside a red | green boundary each side's colour is half interpolated from the other
    img = np.zeros((200, 320, 3), np.uint8)
    img[:, :160, 0] = 200
    img[:, 160:, 1] = 200
    edge = f.process([CameraImage(0.2, "rgb_front", img)])[0].pixels.astype(float)
    assert edge[100, 159, 0] == pytest.approx(100, abs=6)  # a green photosite: red from 200 and 0
    assert edge[100, 160, 1] == pytest.approx(150, abs=6)  # a red photosite: green from 0, 200, 200, 200
    assert edge[100, 100, 0] == pytest.approx(200, abs=6) and edge[100, 220, 1] == pytest.approx(200, abs=6)


def test_exposure_and_white_balance_drift_scale_whole_channels_from_frame_to_frame():
    f = _formation(exposure_drift_std_pct=5.0, white_balance_drift_std_pct=3.0)
    gains = []
    for k in range(400):
        rgb, _ = f.process(_grey(0.1 * (k + 1), 100))
        px = rgb.pixels.reshape(-1, 3)
        assert np.all(px == px[0])  # one gain per channel over the whole image
        gains.append(f.gains("rgb_front"))
        assert px[0] == pytest.approx(np.clip(np.rint(100 * gains[-1]), 0, 255), abs=0)
    lg = np.log(np.array(gains))
    assert np.std(lg[:, 1]) == pytest.approx(0.05, rel=0.5)  # AR(1) with 2 s correlation: 40 s is ~10 samples
    assert np.std(lg[:, 0] - lg[:, 1]) == pytest.approx(0.03, rel=0.5)
    assert np.abs(np.diff(lg[:, 1])).max() < 0.05  # drifts, does not jump


# ---- the same scenario through the env and `simimap record` ------------------------------------------------------
def test_env_and_record_take_the_field_profile(tmp_path):
    from sim.env import UGVEnv
    from sim.log import record_log
    from simimap.logio import read_log

    sc = _small(load_scenario("smoke")).with_overrides(**{"drive.max_duration_s": 0.3})
    env = UGVEnv(scenario=sc)
    try:
        cal = env.sim.realism.calibration
        assert env.sim.realism.config.profile is Profile.FIELD
        assert np.degrees(np.linalg.norm(Rotation.from_matrix(cal.T_lidar_lidartrue[:3, :3]).as_rotvec())
                          ) == pytest.approx(CalibrationEffects.FIELD["lidar_imu_rotation_deg"], abs=1e-12)
    finally:
        env.close()
    lg = read_log(record_log(sc, tmp_path / "log"))
    from sim.world.build import lidar_pose_base

    assert np.array_equal(lg.rig.lidar.T_base_lidar, lidar_pose_base(sc.sensors.lidar))  # the believed mount
    frames = list(lg)
    t = np.concatenate([f.imu.t_s for f in frames])
    period = 1.0 / sc.sensors.imu.rate_hz
    # the IMU stamps run late by the field offset, with the field jitter around it
    offset = RealismConfig().resolved().clocks.lidar_imu_time_offset_s
    d = t - offset
    resid = d - np.round(d / period) * period
    assert len(t) >= 50 and abs(np.mean(resid)) < 1e-4 and 1e-4 < np.std(resid) < 6e-4


# ---- the ablation benchmark's rows -------------------------------------------------------------------------------
def test_bench_realism_rows_switch_exactly_their_effects():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_realism.py"
    spec = importlib.util.spec_from_file_location("bench_realism", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    rows = bench.ablation_rows()
    base = load_scenario("paper_5km")

    def flat(sc):
        r = sc.realism.resolved()
        return {f"{g}.{k}": v for g in RealismConfig.GROUPS for k, v in getattr(r, g).model_dump().items()}

    ideal, field = flat(base.with_overrides(**rows["ideal"])), flat(base.with_overrides(**rows["field"]))
    assert all(v == 0 for v in ideal.values()) and all(v > 0 for v in field.values())
    for group in ("calibration", "clocks", "imu", "lidar_returns", "wind"):
        on = flat(base.with_overrides(**rows[group]))
        assert {k for k in on if on[k] != ideal[k]} == {k for k in field if k.startswith(group + ".")}
    singles = [n for n in rows if "." in n]
    assert len(singles) >= 13
    for name in singles:
        on = flat(base.with_overrides(**rows[name]))
        changed = {k for k in on if on[k] != ideal[k]}
        assert name in changed and on[name] == field[name]
        assert changed - {name} <= {"imu.temperature_rise_k", "imu.temperature_time_constant_s",
                                    "lidar_returns.range_noise_floor_m"}
