"""The simulated round trip through a ROS 2 bag, on smoke (3 s): `simimap record` -> `simimap convert` -> the bag
decodes to the log's frames within the bag's stated precision, passes a schema check of every message type with
the mcap library's own reader, and `simimap localize BAG --map SAT.tif --route ROUTE.geojson` gives the metrics of
`simimap replay LOG`; evo_ape on its TUM files gives its ATE."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")
pytest.importorskip("rasterio")

from simimap.logio import read_log  # noqa: E402
from simimap.results import MethodMetrics  # noqa: E402
from simimap.rosbag import OUSTER_POINT_DTYPE, open_bag  # noqa: E402
from simimap.types import Frame  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TIMING = {"wall_s", "realtime_factor", "stage_ms"}


def simimap(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    proc = subprocess.run([sys.executable, "-m", "testbed.cli", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=900, env={**os.environ, "MUJOCO_GL": "egl"})
    assert proc.returncode == 0, f"simimap {' '.join(args)}: {proc.stderr[-3000:]}"
    return proc


def ideal_smoke(d: Path) -> str:
    """smoke under the ideal realism profile. A bag groups its messages into frames by their stamps; the field
    profile's LiDAR-IMU time offset and exposure-start camera stamps move a few IMU samples and images across a
    frame boundary (to the frame a stamp-synchronising recorder would give them), so frame-for-frame equality with
    the simulator's own frames holds only without those clock effects."""
    path = d / "smoke_ideal.toml"
    path.write_text((ROOT / "scenes" / "smoke.toml").read_text() + '\n[realism]\nprofile = "ideal"\n')
    return str(path)


@pytest.fixture(scope="module")
def trip(tmp_path_factory):
    d = tmp_path_factory.mktemp("bagtrip")
    cache = str(d / "cache")
    scene = ideal_smoke(d)
    simimap("record", scene, "--max-duration", "3", "--out", str(d / "log"))
    simimap("world", scene, "--out", str(d / "world"))
    simimap("convert", str(d / "log"), "--out", str(d / "bag"))
    simimap("replay", str(d / "log"), "--method", "all", "--out", str(d / "replay"), "--cache-dir", cache)
    simimap("localize", str(d / "bag"), "--map", str(d / "world" / "satellite.tif"), "--route",
            str(d / "world" / "route.geojson"), "--method", "all", "--out", str(d / "loc"), "--cache-dir", cache)
    return d


def assert_frames_close(a: Frame, b: Frame) -> None:
    """Equal within the bag's precision: stamps to 1 ns, points to float32, quaternions to 1e-12; the rest exact."""
    ns = 1e-9
    assert a.index == b.index and abs(a.t_s - b.t_s) <= ns
    assert abs(a.scan.t_s - b.scan.t_s) <= ns
    pa, pb = a.scan.points_lidar_m, b.scan.points_lidar_m
    assert pa.shape == pb.shape and pb.dtype == np.float64
    assert np.array_equal(pb, pa.astype(np.float32).astype(np.float64))  # exactly the float32 of each point
    assert np.abs(a.scan.t_point_s - b.scan.t_point_s).max() <= ns
    assert np.array_equal(a.scan.ring, b.scan.ring) and b.scan.ring.dtype == np.uint16
    assert [(i.camera, i.pixels.shape) for i in a.images] == [(i.camera, i.pixels.shape) for i in b.images]
    for x, y in zip(a.images, b.images, strict=True):
        assert abs(x.t_s - y.t_s) <= ns and np.array_equal(x.pixels, y.pixels)  # lossless PNG
    assert len(a.imu) == len(b.imu) and np.abs(a.imu.t_s - b.imu.t_s).max() <= ns
    assert np.array_equal(a.imu.gyro_rad_s, b.imu.gyro_rad_s) and np.array_equal(a.imu.accel_m_s2, b.imu.accel_m_s2)
    assert (a.gnss is None) == (b.gnss is None)
    if a.gnss is not None:
        g, h = a.gnss, b.gnss
        for k in ("lat_deg", "lon_deg", "alt_m", "horizontal_std_m"):
            assert getattr(g, k) == getattr(h, k), k
        assert abs(g.t_s - h.t_s) <= ns and abs(g.yaw_enu_rad - h.yaw_enu_rad) <= 1e-12
    assert abs(a.truth.t_s - b.truth.t_s) <= ns
    assert np.abs(a.truth.T_map_base - b.truth.T_map_base).max() <= 1e-12
    assert np.abs(a.truth.v_map_m_s - b.truth.v_map_m_s).max() <= 1e-12


def test_bag_decodes_to_the_logs_frames(trip):
    lg, bag = read_log(trip / "log"), open_bag(trip / "bag")
    assert len(bag) == len(lg) == 31 and bag.has_truth
    r0, r1 = lg.rig, bag.rig
    assert (r1.lidar.beams, r1.lidar.azimuth_steps, r1.lidar.rate_hz, r1.lidar.min_range_m, r1.lidar.max_range_m) == (
        r0.lidar.beams, r0.lidar.azimuth_steps, r0.lidar.rate_hz, r0.lidar.min_range_m, r0.lidar.max_range_m)
    assert np.abs(r1.lidar.T_base_lidar - r0.lidar.T_base_lidar).max() <= 1e-12  # from /tf_static
    assert np.abs(r1.T_base_imu - r0.T_base_imu).max() <= 1e-12 and r1.imu_rate_hz == r0.imu_rate_hz
    assert [(c.name, c.modality, c.width_px, c.height_px) for c in r1.cameras] == [
        (c.name, c.modality, c.width_px, c.height_px) for c in r0.cameras]
    for c0, c1 in zip(r0.cameras, r1.cameras, strict=True):
        assert np.array_equal(c0.K, c1.K)  # CameraInfo.k is float64
        assert np.abs(c0.T_base_cam - c1.T_base_cam).max() <= 1e-12
    assert bag.metadata == lg.metadata
    n = 0
    for a, b in zip(lg.frames(), bag.frames(), strict=True):
        assert_frames_close(a, b)
        n += 1
    assert n == 31


def test_every_message_passes_a_schema_check_with_the_mcap_reader(trip):
    cams = [c.name for c in read_log(trip / "log").rig.cameras]
    seen = schema_check(trip / "bag", cams)
    assert seen["/ouster/points"] == 31 and seen["/tf_static"] == 1 and seen["/imu/data"] == 31 * 20


def schema_check(bag_dir: Path, cams: list[str]) -> dict[str, int]:
    """Read with `mcap` (not rosbags): every schema is the ROS 2 Humble definition rosbags ships, every message
    decodes with it, and the fields a viewer relies on hold what the ROS 2 conventions say. Returns the message
    count per topic."""
    from mcap.reader import make_reader
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    expect = {
        "/ouster/points": "sensor_msgs/msg/PointCloud2", "/imu/data": "sensor_msgs/msg/Imu",
        "/gnss/fix": "sensor_msgs/msg/NavSatFix", "/gnss/heading": "sensor_msgs/msg/Imu",
        "/tf_static": "tf2_msgs/msg/TFMessage", "/ground_truth/odom": "nav_msgs/msg/Odometry",
    }
    for c in cams:
        expect[f"/cameras/{c}/image_raw/compressed"] = "sensor_msgs/msg/CompressedImage"
        expect[f"/cameras/{c}/camera_info"] = "sensor_msgs/msg/CameraInfo"
    (mcap_path,) = bag_dir.glob("*.mcap")
    seen: dict[str, int] = {}
    with open(mcap_path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        for schema, channel, message in reader.iter_messages():
            assert channel.topic in expect, channel.topic
            assert schema.name == expect[channel.topic] and schema.encoding == "ros2msg"
            assert channel.message_encoding == "cdr"
            assert schema.data.decode() == ts.generate_msgdef(schema.name, ros_version=2)[0]
            msg = ts.deserialize_cdr(message.data, schema.name)
            seen[channel.topic] = seen.get(channel.topic, 0) + 1
            if schema.name == "sensor_msgs/msg/PointCloud2":
                got = [(fl.name, fl.offset, fl.datatype, fl.count) for fl in msg.fields]
                assert got == [("x", 0, 7, 1), ("y", 4, 7, 1), ("z", 8, 7, 1), ("intensity", 16, 7, 1),
                               ("t", 20, 6, 1), ("reflectivity", 24, 4, 1), ("ring", 26, 4, 1),
                               ("ambient", 28, 4, 1), ("range", 32, 6, 1)]  # ouster-ros os_point.h
                assert msg.point_step == OUSTER_POINT_DTYPE.itemsize == 48
                assert msg.row_step == 48 * msg.width and len(msg.data) == msg.row_step * msg.height
                assert msg.header.frame_id == "os_lidar" and not msg.is_bigendian
                # stamped at the revolution's start, logged at its end
                assert message.log_time - (msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec) == 100_000_000
            elif schema.name == "sensor_msgs/msg/CompressedImage":
                assert msg.format in ("rgb8; png compressed bgr8", "mono8; png compressed mono8")
                assert bytes(msg.data[:8]) == b"\x89PNG\r\n\x1a\n"
            elif schema.name == "sensor_msgs/msg/NavSatFix":
                assert msg.position_covariance_type == 2 and msg.status.status >= 0
            elif channel.topic == "/imu/data":
                assert msg.orientation_covariance[0] == -1.0  # orientation not provided (Imu.msg)
            elif channel.topic == "/gnss/heading":
                assert msg.angular_velocity_covariance[0] == -1.0 and msg.linear_acceleration_covariance[0] == -1.0
            elif schema.name == "tf2_msgs/msg/TFMessage":
                from ruamel.yaml import YAML

                (qos,) = YAML(typ="safe").load(channel.metadata["offered_qos_profiles"])
                assert qos["durability"] == 1 and qos["depth"] == 1  # rmw: 1 = transient local (latched)
                frames = {t.child_frame_id for t in msg.transforms}
                assert {t.header.frame_id for t in msg.transforms} == {"base_link"}
                assert frames == {"os_lidar", "imu_link", "gnss_link", *(f"{c}_optical_frame" for c in cams)}
            elif schema.name == "nav_msgs/msg/Odometry":
                assert msg.header.frame_id == "map" and msg.child_frame_id == "base_link"
            elif schema.name == "sensor_msgs/msg/CameraInfo":
                assert msg.distortion_model == "plumb_bob" and not np.any(msg.d)
    assert set(seen) == set(expect)
    return seen


def test_localize_on_the_bag_gives_the_metrics_of_replay(trip):
    """Same frames (to float32 points and ns stamps), same map (GeoTIFF = the log's satellite attachment,
    pixel for pixel) and route (through lon/lat, 1e-9 m): every metric within 1 mm / 0.001 deg of replay's for
    the odometry, 2 cm / 0.05 deg for the map methods. Measured on smoke 3 s at session 4: SimiMapPose 7.5e-6 m
    apart in ATE, ColorMapPose 4e-8, odometry 2e-8; at session 5 (the U-Net retrained on field imagery)
    SimiMapPose 1.4e-3 m in LPE, 0.0024 deg in yaw, the others unchanged; at session 6 (the tuned filter: k = 10,
    the odometry's own noise) SimiMapPose 8.7e-3 m in ATE and 0.025 deg in yaw; at session 7 ColorMapPose
    1.09e-3 m in ATE. Both map methods resample their particles, so a difference at the round-off level (the
    route's lon/lat round trip; for SimiMapPose also the satellite similarity map computed from the map and the
    route) changes resampling draws, and the unconverged 3 s run amplifies it. The odometry has no such step."""
    for method in ("simimappose", "colormappose", "odometry"):
        a = json.loads((trip / "replay" / method / "metrics.json").read_text())
        b = json.loads((trip / "loc" / method / "metrics.json").read_text())
        assert "reference" not in b and MethodMetrics.read(trip / "loc" / method).reference == "truth"
        for k, v in a.items():
            if k in TIMING or k == "health_fraction":
                continue
            if isinstance(v, float):
                tol = 1e-3 if method == "odometry" else (0.05 if k.endswith("_deg") else 0.02)
                assert abs(v - b[k]) <= tol, (method, k, v, b[k])
            elif k == "covariance_quality":
                # a frame near its ellipse's edge flips in or out with the map methods' cm (3 of 31 frames allowed);
                # the stated ellipses agree to 20 %. The mean NEES is not compared: on this unconverged 3 s run the
                # cloud's covariance is a few mm^2, and e' P^-1 e moves by 2 |e| d / sigma^2 (several units) for a
                # position d = 1 cm apart (session 8: ColorMapPose 4.1 vs 3.2 with every position within 2 cm)
                assert v["frames_singular"] == b[k]["frames_singular"], method
                assert abs(v["within_95_ellipse"] - b[k]["within_95_ellipse"]) <= 3 / a["frames"], (method, v, b[k])
                assert b[k]["ellipse_95_area_mean_m2"] == pytest.approx(v["ellipse_95_area_mean_m2"], rel=0.2), method
            else:
                assert v == b[k], (method, k)
        assert (trip / "loc" / method / "trajectories.geojson").is_file()


def test_trajectories_geojson_is_the_tum_in_lon_lat(trip):
    from simimap.gis import read_geotiff
    from simimap.trajectory import read_tum

    geo = read_geotiff(trip / "world" / "satellite.tif").geo
    doc = json.loads((trip / "loc" / "simimappose" / "trajectories.geojson").read_text())
    feats = {f["properties"]["kind"]: f for f in doc["features"]}
    assert set(feats) == {"estimate", "groundtruth", "odometry"}
    for kind, f in feats.items():
        tum = read_tum(trip / "loc" / "simimappose" / f"{kind}.tum")
        ll = np.array(f["geometry"]["coordinates"])
        assert np.all((ll[:, 0] > 105) & (ll[:, 0] < 107) & (ll[:, 1] > 38) & (ll[:, 1] < 39))  # smoke: 105.9E 38.6N
        assert np.abs(geo.lonlat_to_map(ll) - tum.xyz_m[:, :2]).max() < 1e-3
        assert np.allclose(f["properties"]["t_s"], tum.t_s, atol=1e-6)


def test_evo_ape_mean_is_the_ate(trip, tmp_path):
    pytest.importorskip("evo")
    import shutil
    import zipfile

    evo_ape = shutil.which("evo_ape") or str(Path(sys.executable).parent / "evo_ape")
    d = trip / "loc" / "simimappose"
    out = tmp_path / "ape.zip"
    proc = subprocess.run([evo_ape, "tum", str(d / "groundtruth.tum"), str(d / "estimate.tum"), "--project_to_plane",
                           "xy", "--save_results", str(out), "--no_warnings"], capture_output=True, text=True,
                          timeout=300, env={**os.environ, "MPLBACKEND": "Agg"})
    assert proc.returncode == 0, proc.stderr[-2000:]
    with zipfile.ZipFile(out) as z:
        stats = json.loads(z.read("stats.json"))
    ate = json.loads((d / "metrics.json").read_text())["ate_m"]
    assert abs(stats["mean"] - ate) <= 1e-6, (stats["mean"], ate)  # TUM files hold 1e-6 m


def test_record_mcap_writes_the_simulation_as_a_bag(trip, tmp_path):
    """`simimap record --format mcap` passes the schema check and gives the frames of the same drive's npz log
    (the first 0.5 s)."""
    simimap("record", ideal_smoke(tmp_path), "--max-duration", "0.5", "--format", "mcap",
            "--out", str(tmp_path / "bag"))
    assert (tmp_path / "bag" / "metadata.yaml").is_file()
    bag = open_bag(tmp_path / "bag")
    assert bag.geo is not None and bag.metadata["scenario"]["name"] == "smoke"
    assert schema_check(tmp_path / "bag", [c.name for c in bag.rig.cameras])["/ouster/points"] == 6
    frames = list(bag.frames())
    assert len(frames) == 6  # stamped 0.1 .. 0.6 s: the drive stops at the first frame past 0.5 s
    for a, b in zip(read_log(trip / "log").frames(), frames, strict=False):
        assert_frames_close(a, b)


def test_a_bag_without_truth_is_scored_against_its_gnss(trip, tmp_path):
    """No truth topic: the reference is the GNSS/INS (metrics.json says so); smoke's 2 cm GNSS gives nearly the
    truth's ATE."""
    import dataclasses

    from simimap.rosbag import write_bag

    lg = read_log(trip / "log")
    write_bag(tmp_path / "bag", lg.rig, (dataclasses.replace(f, truth=None) for f in lg.frames()), lg.metadata)
    assert not open_bag(tmp_path / "bag").has_truth
    simimap("localize", str(tmp_path / "bag"), "--map", str(trip / "world" / "satellite.tif"), "--route",
            str(trip / "world" / "route.geojson"), "--method", "odometry", "--out", str(tmp_path / "loc"))
    m = json.loads((tmp_path / "loc" / "metrics.json").read_text())
    truth = json.loads((trip / "loc" / "odometry" / "metrics.json").read_text())
    assert m["reference"] == "gnss" and "reference" not in truth  # absent: scored against the truth
    assert m["frames"] == truth["frames"] == 31
    assert m["ate_m"] != truth["ate_m"] and abs(m["ate_m"] - truth["ate_m"]) < 0.1, (m["ate_m"], truth["ate_m"])


def test_a_bag_with_gnss_slower_than_the_lidar_starts_at_the_first_fix_and_ends_at_the_last(trip, tmp_path):
    """A fix in every third frame only (3.3 Hz against the 10 Hz LiDAR) and no truth: the stream runs from the
    frame of the first fix to the frame of the last, and the frames between fixes are scored against the fixes
    interpolated to their times."""
    import dataclasses

    from simimap.rosbag import write_bag
    from simimap.trajectory import read_tum

    lg = read_log(trip / "log")
    frames = [dataclasses.replace(f, truth=None, gnss=f.gnss if f.index % 3 == 2 else None) for f in lg.frames()]
    write_bag(tmp_path / "bag", lg.rig, frames, lg.metadata)
    simimap("localize", str(tmp_path / "bag"), "--map", str(trip / "world" / "satellite.tif"), "--route",
            str(trip / "world" / "route.geojson"), "--method", "odometry", "--out", str(tmp_path / "loc"))
    m = MethodMetrics.read(tmp_path / "loc")
    assert m.reference == "gnss" and m.frames == 28  # frames 2 .. 29
    gt = read_tum(tmp_path / "loc" / "groundtruth.tum")
    assert abs(gt.t_s[0] - frames[2].t_s) < 1e-6 and abs(gt.t_s[-1] - frames[29].t_s) < 1e-6
    truth_xy = np.array([f.truth.T_map_base[:2, 3] for f in lg.frames()][2:30])
    # smoke's 2 cm GNSS over a smooth 6 m drive: the interpolated reference stays within 10 cm of the truth
    assert np.abs(gt.xyz_m[:, :2] - truth_xy).max() < 0.1
