"""Sensor logs on disk: every stream of a drive, with calibration and truth, in a plain inspectable format.

A log is a directory (see docs/LOG_FORMAT.md):

    LOG/
      log.json                  header: format name and version, sensor rig calibration, metadata, frame count
      frames/000000.npz         one frame's arrays (LiDAR points and timestamps, IMU, GNSS, truth), numpy .npz
      frames/000000.front.png   one PNG per camera image of that frame (lossless, RGB)
      ...
      attachments/              optional extra files (the recorder stores the map prior here)

Reading a log back yields frames that are exactly equal, bitwise, to the ones written (arrays keep their
dtype; floats are stored as float64 or in the arrays' own dtype; JSON floats round-trip exactly).

Writing is atomic at the directory level: frames go into a hidden temporary directory next to the target,
which is renamed into place only when the last frame and the header are on disk, so an interrupted write
leaves any existing log untouched (and at most a `.LOG.partial-*` directory behind).

This module is numpy + OpenCV + json only and lives in `simimap` (not `sim`): `simimap replay` runs on a machine
without MuJoCo. The simulator's recorder is sim/log.py.
"""

from __future__ import annotations

import dataclasses
import io
import json
import logging
import os
import re
import shutil
import uuid
import zipfile
import zlib
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from simimap.atomic import move_into_place
from simimap.read_ahead import read_ahead_of
from simimap.types import (
    CameraImage,
    CameraModel,
    Frame,
    GnssFix,
    ImuSamples,
    LidarModel,
    LidarScan,
    Modality,
    SensorRig,
    TruthState,
)

log = logging.getLogger(__name__)

FORMAT_NAME = "simimap-log"
FORMAT_VERSION = 1
HEADER = "log.json"
FRAMES_DIR = "frames"
_NAME_RE = re.compile(r"^[A-Za-z0-9_-]+$")
_STORED_KEYS = frozenset({"scan_points_lidar_m"})
PNG_COMPRESSION = 1  # zlib level of the camera PNGs: fast; levels 3-9 save ~10 % at 2-5x the time


ATTACHMENTS_DIR = "attachments"


class LogError(ValueError):
    """A log path or file is missing, not a log, of an unsupported version, or corrupt (the message says)."""


@dataclass(frozen=True)
class Log:
    """A sensor log opened for reading. Iterating yields its Frames in order (truth included), lazily."""

    path: Path
    rig: SensorRig
    metadata: dict[str, Any]
    n_frames: int
    skip_cameras: frozenset[str] = frozenset()  # cameras of the recorded rig whose images are not read

    def with_cameras(self, modality: Modality) -> Log:
        """This log with only the cameras of `modality` (rig and frames): the others' images are not decoded
        (a PNG costs ~4 ms), for a localizer that never reads them (the BEV uses one modality). Images of a
        camera the rig does not have are still read (FrameAudit counts them)."""
        keep = tuple(c for c in self.rig.cameras if c.modality is modality)
        skip = self.skip_cameras | {c.name for c in self.rig.cameras if c.modality is not modality}
        return dataclasses.replace(self, rig=dataclasses.replace(self.rig, cameras=keep), skip_cameras=skip)

    def __len__(self) -> int:
        return self.n_frames

    def __iter__(self) -> Iterator[Frame]:
        return self.frames()

    def frames(self, read_ahead: int = 0) -> Iterator[Frame]:
        """Frames 0..n_frames-1, read one at a time; with `read_ahead` > 0 a thread reads (and decodes) up to that
        many frames ahead while the caller works on the current one (PNG decoding and zlib release the GIL). A
        frame that cannot be read raises where it falls in the sequence, either way."""
        frames = (self.frame(i) for i in range(self.n_frames))
        return read_ahead_of(frames, read_ahead) if read_ahead > 0 else frames

    def attachment(self, name: str) -> bytes:
        """The bytes of an attachment stored with write_log(attachments=...)."""
        p = self.path / ATTACHMENTS_DIR / name
        if not p.is_file():
            raise LogError(f"{self.path}: the log has no attachment {name!r} (it was recorded without it)")
        return p.read_bytes()

    def frame(self, i: int) -> Frame:
        """Frame number i (0-based)."""
        if not 0 <= i < self.n_frames:
            raise IndexError(f"frame {i} out of range: the log {self.path} has {self.n_frames} frames")
        return _read_frame(self.path / FRAMES_DIR, i, self.skip_cameras)


# ---------------------------------------------------------------------------------------------- rig <-> JSON


def _mat(a: np.ndarray) -> list:
    return np.asarray(a, dtype=np.float64).tolist()


def rig_to_json(rig: SensorRig) -> dict[str, Any]:
    """The rig as plain JSON types (matrices as nested lists of floats, exact)."""
    li = rig.lidar
    return {
        "lidar": {
            "T_base_lidar": _mat(li.T_base_lidar), "beams": int(li.beams),
            "azimuth_steps": int(li.azimuth_steps),
            "rate_hz": float(li.rate_hz), "max_range_m": float(li.max_range_m),
            "min_range_m": float(li.min_range_m),
        },
        "cameras": [
            {
                "name": c.name, "modality": c.modality.value, "width_px": int(c.width_px),
                "height_px": int(c.height_px), "K": _mat(c.K), "T_base_cam": _mat(c.T_base_cam),
                "rate_hz": float(c.rate_hz),
            }
            for c in rig.cameras
        ],
        "T_base_imu": _mat(rig.T_base_imu),
        "imu_rate_hz": float(rig.imu_rate_hz),
    }


def rig_from_json(d: dict[str, Any]) -> SensorRig:
    li = d["lidar"]
    return SensorRig(
        lidar=LidarModel(
            T_base_lidar=np.array(li["T_base_lidar"], dtype=np.float64), beams=int(li["beams"]),
            azimuth_steps=int(li["azimuth_steps"]), rate_hz=float(li["rate_hz"]),
            max_range_m=float(li["max_range_m"]), min_range_m=float(li["min_range_m"]),
        ),
        cameras=tuple(
            CameraModel(
                name=c["name"], modality=Modality(c["modality"]), width_px=int(c["width_px"]),
                height_px=int(c["height_px"]), K=np.array(c["K"], dtype=np.float64),
                T_base_cam=np.array(c["T_base_cam"], dtype=np.float64), rate_hz=float(c["rate_hz"]),
            )
            for c in d["cameras"]
        ),
        T_base_imu=np.array(d["T_base_imu"], dtype=np.float64),
        imu_rate_hz=float(d["imu_rate_hz"]),
    )


# ------------------------------------------------------------------------------------------------ frames


def _frame_stem(i: int) -> str:
    return f"{i:06d}"


def _savez(path: Path, arrays: dict[str, np.ndarray], compress: bool) -> None:
    """numpy.savez with per-array compression: a standard .npz (numpy.load reads it).

    LiDAR points (float64 with noisy mantissas) deflate by only ~10 % at ~50 ms a scan, so they are stored;
    timestamps, rings and the rest shrink many-fold for little time and are deflated when `compress`.
    """
    with zipfile.ZipFile(path, "w", allowZip64=True) as zf:
        for key, val in arrays.items():
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.asanyarray(val), allow_pickle=False)
            deflate = compress and key not in _STORED_KEYS
            zf.writestr(key + ".npy", buf.getvalue(),
                        compress_type=zipfile.ZIP_DEFLATED if deflate else zipfile.ZIP_STORED,
                        compresslevel=1 if deflate else None)


def _write_frame(frames_dir: Path, i: int, frame: Frame, compress: bool) -> None:
    a: dict[str, np.ndarray] = {
        "index": np.int64(frame.index), "t_s": np.float64(frame.t_s),
        "imu_t_s": frame.imu.t_s, "imu_gyro_rad_s": frame.imu.gyro_rad_s,
        "imu_accel_m_s2": frame.imu.accel_m_s2,
    }
    if frame.scan is not None:
        a |= {"scan_t_s": np.float64(frame.scan.t_s), "scan_points_lidar_m": frame.scan.points_lidar_m,
              "scan_t_point_s": frame.scan.t_point_s, "scan_ring": frame.scan.ring}
    if frame.gnss is not None:
        g = frame.gnss
        a["gnss"] = np.array([g.t_s, g.lat_deg, g.lon_deg, g.alt_m, g.yaw_enu_rad, g.horizontal_std_m],
                             dtype=np.float64)
    if frame.truth is not None:
        a |= {"truth_t_s": np.float64(frame.truth.t_s), "truth_T_map_base": frame.truth.T_map_base,
              "truth_v_map_m_s": frame.truth.v_map_m_s}
    names = []
    stem = _frame_stem(i)
    for im in frame.images:
        if not _NAME_RE.match(im.camera):
            raise LogError(
                f"camera name {im.camera!r} cannot be a file name; use letters, digits, '_' or '-'")
        px = np.asarray(im.pixels)
        if px.dtype != np.uint8 or px.ndim != 3 or px.shape[2] != 3:
            raise LogError(f"image of camera {im.camera!r} must be (H,W,3) uint8, got {px.shape} {px.dtype}")
        ok = cv2.imwrite(str(frames_dir / f"{stem}.{im.camera}.png"), np.ascontiguousarray(px[..., ::-1]),
                         [cv2.IMWRITE_PNG_COMPRESSION, PNG_COMPRESSION])
        if not ok:
            raise LogError(f"could not write the PNG of camera {im.camera!r} in {frames_dir}")
        names.append(im.camera)
    a["image_cameras"] = np.array(names, dtype=np.str_)
    a["image_t_s"] = np.array([im.t_s for im in frame.images], dtype=np.float64)
    _savez(frames_dir / f"{stem}.npz", a, compress)


def _read_frame(frames_dir: Path, i: int, skip_cameras: frozenset[str] = frozenset()) -> Frame:
    """Frame i, without the images of `skip_cameras`."""
    stem = _frame_stem(i)
    p = frames_dir / f"{stem}.npz"
    try:
        with np.load(p, allow_pickle=False) as z:
            a = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise LogError(f"{p}: frame file missing; the log is incomplete or was modified") from None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as err:  # truncated or bit-flipped
        raise LogError(f"{p}: unreadable frame file ({err}); the log is incomplete or was modified") from None
    bad = [k for k, v in a.items() if v.dtype.kind not in ("U" if k == "image_cameras" else "iuf")]
    if bad:
        raise LogError(f"{p}: malformed frame file (array {bad[0]!r} holds {a[bad[0]].dtype}, not what the format "
                       "stores); the log is incomplete or was modified")
    try:
        return _frame_from_arrays(a, frames_dir, stem, skip_cameras)
    except LogError:
        raise
    except (KeyError, ValueError, TypeError, IndexError, OverflowError) as err:  # readable, not this format's arrays
        raise LogError(f"{p}: malformed frame file ({type(err).__name__}: {err}); the log is incomplete or was "
                       "modified") from None


def _frame_from_arrays(a: dict[str, np.ndarray], frames_dir: Path, stem: str,
                       skip_cameras: frozenset[str]) -> Frame:
    """A Frame from one frame file's arrays (KeyError, ValueError, TypeError where one is missing or malformed),
    without the images of `skip_cameras`."""
    scan = None
    if "scan_t_s" in a:
        scan = LidarScan(t_s=float(a["scan_t_s"]), points_lidar_m=a["scan_points_lidar_m"],
                         t_point_s=a["scan_t_point_s"], ring=a["scan_ring"])
    gnss = None
    if "gnss" in a:
        g = a["gnss"]
        gnss = GnssFix(t_s=float(g[0]), lat_deg=float(g[1]), lon_deg=float(g[2]), alt_m=float(g[3]),
                       yaw_enu_rad=float(g[4]), horizontal_std_m=float(g[5]))
    truth = None
    if "truth_t_s" in a:
        truth = TruthState(t_s=float(a["truth_t_s"]), T_map_base=a["truth_T_map_base"],
                           v_map_m_s=a["truth_v_map_m_s"])
    images = []
    for name, t in zip(a["image_cameras"].tolist(), a["image_t_s"].tolist(), strict=True):
        if name in skip_cameras:
            continue
        ip = frames_dir / f"{stem}.{name}.png"
        data = ip.read_bytes() if ip.is_file() else None
        px = decode_png(data) if data is not None else None
        if px is None:
            why = "no such file" if data is None else png_damage(data) or "not decodable"
            raise LogError(f"{ip}: image missing or unreadable ({why}); the log is incomplete or was modified")
        images.append(CameraImage(t_s=float(t), camera=name, pixels=cv2.cvtColor(px, cv2.COLOR_BGR2RGB)))
    return Frame(
        index=int(a["index"]), t_s=float(a["t_s"]), scan=scan, images=tuple(images),
        imu=ImuSamples(t_s=a["imu_t_s"], gyro_rad_s=a["imu_gyro_rad_s"], accel_m_s2=a["imu_accel_m_s2"]),
        gnss=gnss, truth=truth,
    )


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def png_damage(data: bytes) -> str | None:
    """What is wrong with a PNG's chunk structure (signature, lengths, CRCs, IEND), or None if it is intact.
    Checked before decoding, so a damaged image is one clear error instead of libpng's own lines on stderr."""
    if not data.startswith(_PNG_SIGNATURE):
        return "no PNG signature"
    i = len(_PNG_SIGNATURE)
    while i + 12 <= len(data):
        n = int.from_bytes(data[i : i + 4], "big")
        kind = data[i + 4 : i + 8]
        end = i + 12 + n
        if end > len(data):
            return f"chunk {kind!r} runs past the end of the file (truncated)"
        if zlib.crc32(data[i + 4 : i + 8 + n]) != int.from_bytes(data[i + 8 + n : end], "big"):
            return f"chunk {kind!r} fails its CRC"
        if kind == b"IEND":
            return None
        i = end
    return "no IEND chunk (truncated)"


def decode_png(data: bytes) -> np.ndarray | None:
    """(H,W,3) uint8 BGR pixels of an intact PNG, else None."""
    if png_damage(data) is not None:
        return None
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)


# ------------------------------------------------------------------------------------------------ public API


def write_log(
    path: str | Path,
    rig: SensorRig,
    frames: Iterable[Frame],
    metadata: dict[str, Any],
    overwrite: bool = False,
    compress: bool = True,
    attachments: Mapping[str, bytes] | None = None,
) -> Path:
    """Write a sensor log directory at `path` and return its path.

    rig: calibration of every sensor; frames: the stream (consumed once, written as it comes); metadata:
    JSON-serialisable dict (e.g. {"scenario": scenario.model_dump(mode="json"), "seed": 3}). An existing log
    at `path` is replaced only with overwrite=True, and only once the new one is complete; a path that exists
    but is not a log is never replaced. compress: zlib-compress the .npz files (PNG is always compressed).
    attachments: extra files (name -> bytes) stored under LOG/attachments/, e.g. the map prior.
    """
    path = Path(path)
    if path.exists():
        if not (path / HEADER).is_file():
            raise LogError(f"{path} exists and is not a sensor log; choose another --out path")
        if not overwrite:
            raise LogError(f"{path} already holds a sensor log; delete it or pass overwrite=True")
    if not path.parent.is_dir():
        raise LogError(f"cannot write the log {path}: the folder {path.parent} does not exist")
    try:
        meta_json = json.dumps(metadata, allow_nan=True)
    except (TypeError, ValueError) as err:
        raise LogError(
            f"log metadata must be JSON-serialisable (plain dict/list/str/number): {err}") from None
    tmp = path.parent / f".{path.name}.partial-{uuid.uuid4().hex[:8]}"
    (tmp / FRAMES_DIR).mkdir(parents=True)
    try:
        n = 0
        for frame in frames:
            _write_frame(tmp / FRAMES_DIR, n, frame, compress)
            n += 1
        for name, data in (attachments or {}).items():
            if "/" in name or name.startswith("."):
                raise LogError(f"attachment name {name!r} must be a plain file name")
            (tmp / ATTACHMENTS_DIR).mkdir(exist_ok=True)
            (tmp / ATTACHMENTS_DIR / name).write_bytes(data)
        header = {
            "format": FORMAT_NAME, "version": FORMAT_VERSION, "n_frames": n,
            "rig": rig_to_json(rig), "metadata": json.loads(meta_json),
        }
        with open(tmp / HEADER, "w", encoding="utf-8") as f:
            json.dump(header, f, indent=1)
            f.flush()
            os.fsync(f.fileno())
        move_into_place(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    log.info("wrote %d frames to %s", n, path)
    return path


def read_log(path: str | Path) -> Log:
    """Open a sensor log written by `write_log` (the frames are read lazily while iterating)."""
    path = Path(path)
    if not path.exists():
        raise LogError(f"{path}: no such sensor log")
    if not path.is_dir():
        raise LogError(f"{path} is a file; a sensor log is a directory holding {HEADER} and {FRAMES_DIR}/")
    hp = path / HEADER
    if not hp.is_file():
        raise LogError(f"{path} is not a sensor log: it has no {HEADER}")
    try:
        header = json.loads(hp.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as err:
        raise LogError(f"{hp}: unreadable header ({err})") from None
    if not isinstance(header, dict) or header.get("format") != FORMAT_NAME:
        raise LogError(f"{hp}: not a {FORMAT_NAME} header")
    if header.get("version") != FORMAT_VERSION:
        raise LogError(f"{hp}: log format version {header.get('version')} is not supported "
                       f"(this build reads version {FORMAT_VERSION})")
    try:
        rig = rig_from_json(header["rig"])
        n = int(header["n_frames"])
        metadata = header["metadata"]
    except (KeyError, TypeError, ValueError, IndexError, OverflowError) as err:
        raise LogError(f"{hp}: malformed header ({err!r})") from None
    if not isinstance(metadata, dict) or n < 0:
        raise LogError(f"{hp}: malformed header (metadata must be an object, n_frames >= 0); the log was modified")
    _check_rig(rig, hp)
    return Log(path=path, rig=rig, metadata=metadata, n_frames=n)


def _check_rig(rig: SensorRig, where: Path) -> None:
    """A calibration the localizer can use: finite 4x4 rigid transforms, a 3x3 K, positive sizes and rates."""
    li = rig.lidar
    problems = []
    mats = {"lidar T_base_lidar": li.T_base_lidar, "T_base_imu": rig.T_base_imu}
    mats |= {f"camera {c.name} T_base_cam": c.T_base_cam for c in rig.cameras}
    for name, T in mats.items():
        if T.shape != (4, 4) or not np.isfinite(T).all():
            problems.append(f"{name} is not a finite 4x4 matrix")
    names = [c.name for c in rig.cameras]
    if not all(isinstance(n, str) and _NAME_RE.match(n) for n in names) or len(set(map(str, names))) != len(names):
        problems.append(f"camera names {names} must be distinct plain names (letters, digits, '_', '-')")
    for c in rig.cameras:
        if (c.K.shape != (3, 3) or not np.isfinite(c.K).all() or not 0 < c.width_px <= 16384
                or not 0 < c.height_px <= 16384 or not 0 < c.rate_hz <= 1000):
            problems.append(f"camera {c.name}: K must be a finite 3x3 matrix, sizes 1..16384 px, rate 0..1000 Hz")
    if (not 0 < li.beams <= 1024 or not 0 < li.azimuth_steps <= 65536 or not 0 < li.rate_hz <= 1000
            or not 0 <= li.min_range_m < li.max_range_m <= 10000):
        problems.append("lidar: beams 1..1024, azimuth_steps 1..65536, rate_hz 0..1000 and "
                        "0 <= min_range_m < max_range_m <= 10 km")
    if not 0 < rig.imu_rate_hz <= 100000:
        problems.append("imu_rate_hz must lie in 0..100000")
    if problems:
        raise LogError(f"{where}: bad calibration in the header: {problems[0]}"
                       f"{f' (+{len(problems) - 1} more)' if len(problems) > 1 else ''}; the log was modified")


def frames_equal(a: Frame, b: Frame, truth: bool = True) -> bool:
    """True if two frames hold bitwise-identical data (same dtypes, shapes and bytes), truth included."""

    def same(x: Any, y: Any) -> bool:
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            x, y = np.asarray(x), np.asarray(y)
            return x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes()
        if isinstance(x, float) and isinstance(y, float):
            return x == y or (np.isnan(x) and np.isnan(y))
        return type(x) is type(y) and x == y

    def same_obj(x: Any, y: Any, fields: tuple[str, ...]) -> bool:
        if x is None or y is None:
            return x is None and y is None
        return all(same(getattr(x, f), getattr(y, f)) for f in fields)

    return (
        same(a.index, b.index) and same(a.t_s, b.t_s)
        and same_obj(a.scan, b.scan, ("t_s", "points_lidar_m", "t_point_s", "ring"))
        and len(a.images) == len(b.images)
        and all(same_obj(x, y, ("t_s", "camera", "pixels")) for x, y in zip(a.images, b.images, strict=True))
        and same_obj(a.imu, b.imu, ("t_s", "gyro_rad_s", "accel_m_s2"))
        and same_obj(a.gnss, b.gnss, ("t_s", "lat_deg", "lon_deg", "alt_m", "yaw_enu_rad",
                                      "horizontal_std_m"))
        and (not truth or same_obj(a.truth, b.truth, ("t_s", "T_map_base", "v_map_m_s")))
    )
