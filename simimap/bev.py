"""Local BEV perception image (paper §III-B): colourize LiDAR points from the cameras, accumulate, rasterize.

Per frame (`BevBuilder.update(frame, odom)`):

1. Deskew the scan (points are in the LiDAR frame at their own times) to the base frame at the scan stamp with a
   constant-velocity model from the last two odometry poses (first order in the rotation: error < 1 cm at 50 m).
2. Colourize (paper: "using the extrinsic calibration matrix between the LiDAR and the camera, we color the LiDAR
   point cloud"): each point is moved to the base frame at the image's stamp, into the camera (T_base_cam, OpenCV
   axes) and through K. Occlusion: a per-camera z-buffer on blocks of `zbuffer_block_px` pixels (the LiDAR is
   sparser than the image, ~2 px between points, so a per-pixel buffer would let background points through the
   gaps of the foreground); a point farther than the block's nearest point (plus a tolerance) is hidden and takes
   no colour, so it cannot take the colour of what hides it. Points seen by several cameras take the colour
   of the camera that sees them closest to its optical axis (least distortion and vignetting).
3. Accumulate in the odometry frame (paper: "accumulating multiple frames of LiDAR point cloud data with color
   information using the pose sequence provided by the odometry"): a north-up rolling raster at `m_per_px`
   around the vehicle, updated with the new points only (the cost per frame does not grow with the window; the
   raster is shifted by whole pixels when the vehicle nears its edge).
4. Rasterize (paper: "projecting the x and y coordinates of each point onto the image grid ... 0.2 m per pixel
   ... 500x500"): one nearest-neighbour warpAffine of the rolling raster to the vehicle-aligned output image,
   centred on the current odometry pose (image up = vehicle forward, see `simimap.types.BevImage`).

What a pixel shows where several points fall on it: the **highest** point. The satellite map is a top-down
orthophoto: it sees canopy, bush tops and rock tops, never the ground under them, so the BEV pixel must show
the top surface too (lower points under a crown would paint the trail or grass the satellite cannot see).
Among points within `height_tie_m` of the top (the ground itself, with range noise and roughness), the
**nearest** observation (range from the LiDAR) wins: a camera pixel covers ground that grows with the range
and, at grazing incidence, much faster (one 0.3 deg pixel spans ~1.5 m of ground at 30 m from a 1.7 m mount), so
the nearest look is the sharpest and least smeared by the deskew and calibration errors. Cells not re-observed within the accumulation
window (`window_frames` frames or `window_m` metres travelled) are forgotten and count as unobserved.

The `observed` mask is False where no point landed within the window (the paper's black holes, ignored by NCC).
"""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np
from pydantic import Field

from simimap.config import Config
from simimap.types import (
    BevImage,
    CameraModel,
    Frame,
    Modality,
    OdometryOutput,
    SensorRig,
    pose2_from_matrix,
)

log = logging.getLogger(__name__)

_NEVER = -(2**30)  # frame index of a never-observed cell


class BevConfig(Config):
    """Configuration of `BevBuilder`. Units in the names."""

    size_px: int = Field(500, ge=16, le=4096)  # output width = height (paper: 500)
    m_per_px: float = Field(0.2, gt=0.01, le=5.0)  # paper: 0.2, the satellite map's resolution
    modality: Modality = Modality.RGB  # cameras used for colour (night: Modality.IR, the paper's IR cameras)
    window_frames: int | None = Field(
        100, ge=1
    )  # forget cells not observed in the last N frames (None: never)
    window_m: float | None = Field(
        None, gt=0.0
    )  # forget cells observed more than this distance travelled ago
    max_range_m: float = Field(60.0, gt=1.0)  # points farther from the LiDAR are not used (coarse colour)
    min_height_m: float = Field(-5.0)  # points outside [min, max] height in the base frame are dropped
    max_height_m: float = Field(12.0)
    ego_box_m: tuple[float, float, float] = (-2.5, 2.5, 1.4)  # x_min, x_max, |y| max: the vehicle itself
    min_depth_m: float = Field(0.5, gt=0.0)  # in front of the camera
    zbuffer_block_px: int = Field(4, ge=1, le=64)
    occlusion_tol_rel: float = Field(0.05, ge=0.0)  # hidden if depth > zmin (1 + rel) + abs
    occlusion_tol_m: float = Field(0.3, ge=0.0)
    height_tie_m: float = Field(0.15, ge=0.0)
    deskew: bool = True
    raster_margin_px: int = Field(120, ge=8)  # recentre the rolling raster when the vehicle is this far off


def _rot_small(phi: np.ndarray, p: np.ndarray) -> np.ndarray:
    """First-order rotation of points p (N,3) by rotation vectors phi (N,3): p + phi x p."""
    return p + np.cross(phi, p)


def _so3_log(R: np.ndarray) -> np.ndarray:
    c = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    th = float(np.arccos(c))
    w = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return w if th < 1e-8 else w * th / np.sin(th)


def colorize_points(
    points_base_m: np.ndarray,
    frame: Frame,
    cameras: tuple[CameraModel, ...],
    cfg: BevConfig,
    motion_twist: tuple[np.ndarray, np.ndarray, float] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Colours of points from the frame's images, with occlusion handling.

    points_base_m: (N,3) points in the base frame at `frame.t_s`. cameras: the calibrations to use (those whose
    image is missing from the frame are skipped). motion_twist: (phi (3,) rad, t (3,) m, dt s), the base's motion
    over the last frame (previous base -> base), to move points to an image's own stamp; None: static.
    Returns (rgb (N,3) uint8, coloured (N,) bool).
    """
    n = len(points_base_m)
    rgb = np.zeros((n, 3), dtype=np.uint8)
    best = np.full(n, np.inf)
    for cam in cameras:
        im = frame.image(cam.name)
        if im is None:
            continue
        img = np.asarray(im.pixels)
        if img.ndim != 3 or img.shape[0] != cam.height_px or img.shape[1] != cam.width_px:
            log.warning(
                "camera %s: image of shape %s, calibration says %dx%d: skipped",
                cam.name,
                img.shape,
                cam.width_px,
                cam.height_px,
            )
            continue
        p = points_base_m
        if motion_twist is not None and abs(im.t_s - frame.t_s) > 1e-6:
            phi, tr, dt = motion_twist
            tau = (im.t_s - frame.t_s) / dt  # base at the image stamp = exp(tau xi) in the base at t_s
            # p_img = exp(tau xi)^-1 p ~ R(-tau phi) (p - tau t)
            p = _rot_small(np.broadcast_to(-tau * phi, p.shape), p - tau * tr)
        T = cam.T_base_cam
        pc = (p - T[:3, 3]) @ T[:3, :3]  # (N,3) camera frame (OpenCV: x right, y down, z forward)
        z = pc[:, 2]
        front = z > cfg.min_depth_m
        idx = np.flatnonzero(front)
        if len(idx) == 0:
            continue
        zf = z[idx]
        K = cam.K
        u = K[0, 0] * pc[idx, 0] / zf + K[0, 2]
        v = K[1, 1] * pc[idx, 1] / zf + K[1, 2]
        # pixel centres at integers (OpenCV): pixel (col, row) covers [col-0.5, col+0.5)
        col = np.floor(u + 0.5).astype(np.int64)
        row = np.floor(v + 0.5).astype(np.int64)
        inside = (col >= 0) & (col < cam.width_px) & (row >= 0) & (row < cam.height_px)
        idx, zf, col, row, u, v = idx[inside], zf[inside], col[inside], row[inside], u[inside], v[inside]
        if len(idx) == 0:
            continue
        b = cfg.zbuffer_block_px
        bw = (cam.width_px + b - 1) // b
        bh = (cam.height_px + b - 1) // b
        block = (row // b) * bw + (col // b)
        zbuf = np.full(bw * bh, np.inf)
        np.minimum.at(zbuf, block, zf)
        visible = zf <= zbuf[block] * (1.0 + cfg.occlusion_tol_rel) + cfg.occlusion_tol_m
        # camera choice: nearest to the optical axis (normalized image radius)
        score = np.hypot((u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1])
        take = visible & (score < best[idx])
        ti = idx[take]
        best[ti] = score[take]
        rgb[ti] = img[row[take], col[take], :3]
    return rgb, np.isfinite(best)


class BevBuilder:
    """Incremental BEV perception image. Call `update(frame, odom)` once per frame, in time order.

    State: a north-up raster over the odometry frame (`raster_px` square, `m_per_px`), holding per cell the
    colour, the height (odometry z) of the point shown, the frame index and the travelled distance when it was
    observed.
    """

    def __init__(self, rig: SensorRig, cfg: BevConfig | None = None) -> None:
        self.rig = rig
        self.cfg = cfg or BevConfig()
        c = self.cfg
        self.cameras = tuple(cm for cm in rig.cameras if cm.modality == c.modality)
        if rig.cameras and not self.cameras:
            log.warning(
                "the rig has no %s camera (cameras: %s): the BEV stays uncoloured",
                c.modality.value,
                [cm.name for cm in rig.cameras],
            )
        # the rolling raster must hold the rotated output (half-diagonal) plus the recentring margin
        half_diag = int(np.ceil(c.size_px * np.sqrt(0.5))) + 2
        self.raster_px = int(2 * (half_diag + c.raster_margin_px))
        self._T_base_lidar = np.asarray(rig.lidar.T_base_lidar, dtype=np.float64)
        self.reset()

    def reset(self) -> None:
        n = self.raster_px
        self._rgb = np.zeros((n, n, 3), dtype=np.uint8)
        self._z = np.full((n, n), -np.inf, dtype=np.float32)
        self._frame_idx = np.full((n, n), _NEVER, dtype=np.int32)
        self._dist = np.full((n, n), -1e30, dtype=np.float32)
        self._range = np.full((n, n), np.inf, dtype=np.float32)  # range of the observation shown, m
        self._x0 = None  # odometry-frame x of the raster's west edge
        self._y0 = None  # odometry-frame y of the raster's north edge
        self._count = 0
        self._odometer_m = 0.0
        self._T_prev: np.ndarray | None = None
        self._t_prev: float | None = None

    # -- raster bookkeeping -------------------------------------------------------------------------------------

    def _recentre(self, x: float, y: float) -> None:
        """Keep (x, y) within the margin of the raster centre by shifting the raster by whole pixels."""
        c, n = self.cfg, self.raster_px
        res = c.m_per_px
        if self._x0 is None:
            self._x0 = np.floor(x / res) * res - n / 2 * res
            self._y0 = np.floor(y / res) * res + n / 2 * res
            return
        col = (x - self._x0) / res
        row = (self._y0 - y) / res
        if abs(col - n / 2) < c.raster_margin_px and abs(row - n / 2) < c.raster_margin_px:
            return
        dc = int(round(col - n / 2))
        dr = int(round(row - n / 2))
        for arr, fill in (
            (self._rgb, 0),
            (self._z, -np.inf),
            (self._frame_idx, _NEVER),
            (self._dist, -1e30),
            (self._range, np.inf),
        ):
            shifted = np.full_like(arr, fill)
            src_r = slice(max(dr, 0), n + min(dr, 0))
            dst_r = slice(max(-dr, 0), n + min(-dr, 0))
            src_c = slice(max(dc, 0), n + min(dc, 0))
            dst_c = slice(max(-dc, 0), n + min(-dc, 0))
            shifted[dst_r, dst_c] = arr[src_r, src_c]
            arr[...] = shifted
        self._x0 += dc * res
        self._y0 -= dr * res

    def _insert(self, p_odom: np.ndarray, rgb: np.ndarray, range_m: np.ndarray) -> None:
        """Write coloured points (N,3) odometry frame with their colours (N,3) and LiDAR ranges (N,) into the
        raster: per cell the highest point (ties within height_tie_m: the nearest), see the module docstring."""
        c, n = self.cfg, self.raster_px
        res = c.m_per_px
        col = np.floor((p_odom[:, 0] - self._x0) / res).astype(np.int64)
        row = np.floor((self._y0 - p_odom[:, 1]) / res).astype(np.int64)
        ok = (col >= 0) & (col < n) & (row >= 0) & (row < n)
        if not ok.any():
            return
        cell = row[ok] * n + col[ok]
        z = p_odom[ok, 2].astype(np.float32)
        rgb, rng = rgb[ok], range_m[ok].astype(np.float32)
        # the highest new point per cell: sort by (cell, z), keep each cell's last
        order = np.lexsort((z, cell))
        cs = cell[order]
        last = np.ones(len(cs), dtype=bool)
        last[:-1] = cs[1:] != cs[:-1]
        sel = order[last]
        cell, z, rgb, rng = cell[sel], z[sel], rgb[sel], rng[sel]
        zf = self._z.reshape(-1)
        fi = self._frame_idx.reshape(-1)
        di = self._dist.reshape(-1)
        ri = self._range.reshape(-1)
        expired = ~self._valid(fi[cell], di[cell])
        z_old = zf[cell]
        higher = z > z_old + c.height_tie_m
        tie = (z >= z_old - c.height_tie_m) & ~higher
        win = expired | higher | (tie & (rng <= ri[cell]))
        cell, z, rgb, rng = cell[win], z[win], rgb[win], rng[win]
        zf[cell] = z
        ri[cell] = rng
        fi[cell] = self._count
        di[cell] = self._odometer_m
        self._rgb.reshape(-1, 3)[cell] = rgb

    def _valid(self, frame_idx: np.ndarray, dist: np.ndarray) -> np.ndarray:
        """Cells observed within the accumulation window."""
        c = self.cfg
        ok = frame_idx > _NEVER
        if c.window_frames is not None:
            ok &= (self._count - frame_idx) < c.window_frames
        if c.window_m is not None:
            ok &= (self._odometer_m - dist) <= c.window_m
        return ok

    # -- main ---------------------------------------------------------------------------------------------------

    def _scan_points_base(
        self, frame: Frame, twist: tuple[np.ndarray, np.ndarray, float] | None
    ) -> np.ndarray:
        """(N,3) usable scan points in the base frame at frame.t_s (deskewed); (0,3) if the scan is unusable."""
        c = self.cfg
        scan = frame.scan
        if scan is None:
            return np.zeros((0, 3))
        p = np.asarray(scan.points_lidar_m, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
            return np.zeros((0, 3))
        r = np.linalg.norm(p, axis=1)
        ok = np.isfinite(r) & (r <= c.max_range_m)
        t_pt = np.asarray(scan.t_point_s, dtype=np.float64)
        if len(t_pt) != len(p):
            t_pt = np.full(len(p), frame.t_s)
        ok &= np.isfinite(t_pt)
        p, t_pt = p[ok], t_pt[ok]
        T = self._T_base_lidar
        pb = p @ T[:3, :3].T + T[:3, 3]
        if c.deskew and twist is not None:
            phi, tr, dt = twist
            tau = ((t_pt - frame.t_s) / dt)[
                :, None
            ]  # <= 0: the point's base pose is exp(tau xi) in the end base
            pb = _rot_small(tau * phi, pb) + tau * tr
        e = c.ego_box_m
        keep = ~((pb[:, 0] > e[0]) & (pb[:, 0] < e[1]) & (np.abs(pb[:, 1]) < e[2]))
        keep &= (pb[:, 2] >= c.min_height_m) & (pb[:, 2] <= c.max_height_m)
        return pb[keep]

    def update(self, frame: Frame, odom: OdometryOutput) -> BevImage:
        """Add the frame's coloured points at the odometry pose and return the current BEV image.

        Never raises on bad sensor data: a missing scan or camera image only leaves pixels unobserved.
        """
        c = self.cfg
        T = np.asarray(odom.T_odom_base, dtype=np.float64)
        twist = None
        if self._T_prev is not None and self._t_prev is not None:
            dt = float(frame.t_s - self._t_prev)
            if 0.0 < dt < 1.0:
                d = np.linalg.inv(self._T_prev) @ T
                twist = (_so3_log(d[:3, :3]), d[:3, 3].copy(), dt)
            self._odometer_m += float(np.linalg.norm(T[:2, 3] - self._T_prev[:2, 3]))
        self._recentre(float(T[0, 3]), float(T[1, 3]))
        pts = self._scan_points_base(frame, twist)
        if len(pts) and self.cameras:
            rgb, coloured = colorize_points(pts, frame, self.cameras, c, twist)
            if coloured.any():
                pc = pts[coloured]
                p_odom = pc @ T[:3, :3].T + T[:3, 3]
                rng = np.linalg.norm(pc - self._T_base_lidar[:3, 3], axis=1)
                self._insert(p_odom, rgb[coloured], rng)
        self._T_prev, self._t_prev = T, float(frame.t_s)
        image = self._render(T, float(frame.t_s))
        self._count += 1
        return image

    def _render(self, T_odom_base: np.ndarray, t_s: float) -> BevImage:
        """Warp the rolling raster into the vehicle-aligned output (nearest neighbour: no colour bleeding
        into unobserved pixels)."""
        c = self.cfg
        res, w = c.m_per_px, c.size_px
        center = pose2_from_matrix(T_odom_base)
        cy_, sy_ = np.cos(center.yaw_rad), np.sin(center.yaw_rad)
        h = (w - 1) / 2.0
        M = self._affine(center.x_m, center.y_m, cy_, sy_, h)
        flags = cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP
        pixels = cv2.warpAffine(
            self._rgb, M, (w, w), flags=flags, borderMode=cv2.BORDER_CONSTANT, borderValue=0
        )
        meta = np.dstack([self._frame_idx.astype(np.float32), self._dist])
        meta_o = cv2.warpAffine(
            meta, M, (w, w), flags=flags, borderMode=cv2.BORDER_CONSTANT, borderValue=(float(_NEVER), -1e30)
        )
        observed = self._valid(meta_o[..., 0].astype(np.int64), meta_o[..., 1])
        pixels[~observed] = 0
        return BevImage(t_s=t_s, pixels=pixels, observed=observed, center_odom=center, m_per_px=res)

    def _affine(self, cx: float, cy: float, c: float, s: float, h: float) -> np.ndarray:
        """2x3 map from output pixel (co, ro) to raster pixel (col, row)."""
        res = self.cfg.m_per_px
        # fwd = (h - ro) res ; left = (h - co) res
        # x = cx + c fwd - s left ; col = (x - x0)/res - 0.5
        #   = (cx - x0)/res - 0.5 + c (h - ro) - s (h - co)
        # y = cy + s fwd + c left ; row = (y0 - y)/res - 0.5
        #   = (y0 - cy)/res - 0.5 - s (h - ro) - c (h - co)
        return np.array(
            [
                [s, -c, (cx - self._x0) / res - 0.5 + (c - s) * h],
                [c, s, (self._y0 - cy) / res - 0.5 - (s + c) * h],
            ]
        )


def save_bev_png(bev: BevImage, path: str | Path, mask_alpha: bool = False) -> Path:
    """Write a BEV image as PNG: unobserved pixels black (the paper's figures), or transparent with
    `mask_alpha`. Returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    img = np.where(bev.observed[..., None], bev.pixels, 0).astype(np.uint8)
    bgr = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    if mask_alpha:
        bgr = np.dstack([bgr, bev.observed.astype(np.uint8) * 255])
    if not cv2.imwrite(str(path), bgr):
        raise OSError(f"could not write the BEV image to {path}: check that the directory is writable")
    return path
