"""Masked normalized cross-correlation (paper eq. 3) of a vehicle-aligned BEV image against a north-up map,
for many candidate poses at once.

Eq. 3 (not mean-subtracted), summed only over the BEV's observed pixels (and over channels for colour images):

    R(pose) = sum_m G * S_pose / sqrt( sum_m G^2 * sum_m S_pose^2 )

G is the BEV image (vehicle-aligned: image up = vehicle +x, image left = vehicle +y, centred on the vehicle),
S_pose the map patch of the same size cut out around `pose` with the pose's heading (bilinear interpolation,
zero outside the map), sum_m the sum over observed pixels.

Two evaluations of the same quantity:

- `ncc_reference` (in `simimap.reference`, with the project's other reference paths): the literal one. For
  each pose, warp (rotate + crop) an H x W patch of the map and correlate.
- `ncc_fast`: exact on a discretization. Poses are snapped to a yaw grid (`yaw_bin_deg`) and, per yaw, to a
  lattice of one BEV pixel along the vehicle's axes (`snap_poses`). All poses of one yaw bin are then integer
  pixel shifts of each other *in the rotated patch*, so the map is warped once per bin into a window that
  holds every particle's patch, and each particle's sums are taken over shifted views of that window (numba,
  contiguous rows). `ncc_fast(p) == ncc_reference(snap_poses(p))` to about 1e-7 (float32 row sums; both
  sample the map with the same OpenCV bilinear warp).
- `ncc_dense`: the same sums for *every* lattice shift in a square window (FFT correlation via
  cv2.matchTemplate), for the coarse initialization scan.

Pose arrays are (N,3) float64 [x_m, y_m, yaw_rad] in the map frame of the raster.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numba
import numpy as np

from simimap.geo import GeoRaster, MapCanvas

log = logging.getLogger(__name__)


# ------------------------------------------------------------------------------------------------------------
# geometry: BEV pixel -> map pixel


def patch_affine(
    canvas: MapCanvas, pose: np.ndarray, bev_shape: tuple[int, int], bev_m_per_px: float
) -> np.ndarray:
    """(2,3) affine A with [col_map, row_map] = A @ [col_bev, row_bev, 1] for a BEV centred on `pose`.

    BEV pixel (c, r) lies fwd = (cy - r) * m and left = (cx - c) * m from the vehicle, with (cx, cy) =
    ((W-1)/2, (H-1)/2) and m = bev_m_per_px; the map point is xy + R(yaw) [fwd, left]; map pixels follow
    MapCanvas (north-up, row 0 north, centres at integers).
    """
    h, w = bev_shape
    cx, cy = (w - 1) / 2.0, (h - 1) / 2.0
    k = bev_m_per_px / canvas.m_per_px
    c, s = np.cos(pose[2]), np.sin(pose[2])
    pc, pr = canvas.map_to_px(np.asarray(pose[:2], dtype=np.float64))
    # col = pc + k (s (c_b - cx) - c (r_b - cy)),  row = pr + k (c (c_b - cx) + s (r_b - cy))
    return np.array(
        [
            [k * s, -k * c, pc - k * s * cx + k * c * cy],
            [k * c, k * s, pr - k * c * cx - k * s * cy],
        ],
        dtype=np.float64,
    )


def _warp(src: np.ndarray, A: np.ndarray, out_w: int, out_h: int) -> np.ndarray:
    """Sample src at A @ [c, r, 1] for an out_h x out_w grid (bilinear, 0 outside), as float32 (H,W,C).

    Only the source block the output touches is handed to OpenCV (a view), so huge maps cost nothing extra.
    """
    corners = np.array([[0, 0, 1], [out_w - 1, 0, 1], [0, out_h - 1, 1], [out_w - 1, out_h - 1, 1]], float)
    uv = corners @ A.T
    c0 = int(np.floor(uv[:, 0].min())) - 2
    r0 = int(np.floor(uv[:, 1].min())) - 2
    c1 = int(np.ceil(uv[:, 0].max())) + 3
    r1 = int(np.ceil(uv[:, 1].max())) + 3
    hs, ws = src.shape[:2]
    c0, r0 = max(c0, 0), max(r0, 0)
    c1, r1 = min(c1, ws), min(r1, hs)
    ch = 1 if src.ndim == 2 else src.shape[2]
    if c1 <= c0 or r1 <= r0:
        return np.zeros((out_h, out_w, ch), np.float32)
    block = src[r0:r1, c0:c1]
    A2 = A.copy()
    A2[:, 2] -= (c0, r0)
    planes = [block] if ch <= 4 else [np.ascontiguousarray(block[..., i]) for i in range(ch)]
    outs = []
    for p in planes:
        o = cv2.warpAffine(
            p,  # a row-strided view is fine for OpenCV: no copy of the source block
            A2,
            (out_w, out_h),
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=0,
        )
        outs.append(o.reshape(out_h, out_w, -1))
    return np.concatenate(outs, axis=2).astype(np.float32, copy=False)


def warp_patch(
    raster: GeoRaster, pose: np.ndarray, bev_shape: tuple[int, int], bev_m_per_px: float
) -> np.ndarray:
    """The map patch S_pose that a BEV of `bev_shape` centred on `pose` sees: (H,W,C) float32."""
    A = patch_affine(raster.canvas, np.asarray(pose, float), bev_shape, bev_m_per_px)
    return _warp(raster.pixels, A, bev_shape[1], bev_shape[0])


def as_hwc(img: np.ndarray) -> np.ndarray:
    img = np.asarray(img)
    return (img[..., None] if img.ndim == 2 else img).astype(np.float32, copy=False)


def check_inputs(raster: GeoRaster, bev: np.ndarray, observed: np.ndarray, poses: np.ndarray) -> np.ndarray:
    if observed.shape != bev.shape[:2]:
        raise ValueError(f"observed mask {observed.shape} must match the BEV image {bev.shape[:2]}")
    ch_b = 1 if bev.ndim == 2 else bev.shape[2]
    ch_m = 1 if raster.pixels.ndim == 2 else raster.pixels.shape[2]
    if ch_b != ch_m:
        raise ValueError(
            f"BEV has {ch_b} channel(s) but the map has {ch_m}: match a similarity BEV against the "
            "similarity map and an RGB BEV against the RGB orthophoto"
        )
    p = np.atleast_2d(np.asarray(poses, dtype=np.float64))
    if p.shape[1] != 3:
        raise ValueError(f"poses must be (N,3) [x_m, y_m, yaw_rad], got {p.shape}")
    return p


def ncc_from_sums(num: np.ndarray, gg: float, ss: np.ndarray) -> np.ndarray:
    den = np.sqrt(gg * ss)
    out = np.zeros_like(num, dtype=np.float64)
    ok = den > 1e-12
    out[ok] = num[ok] / den[ok]
    return out


def _zncc_from_sums(num: np.ndarray, ss: np.ndarray, s1: np.ndarray, gg: float, n: int) -> np.ndarray:
    """Zero-mean NCC from sums with a *centred* BEV G' = (G - mean_obs G)·m: num = sum G' S (= sum G'(S - mean
    S), as sum G' = 0), gg = sum G'^2, ss = sum m S^2 and s1 (N,C) the per-channel sums of m S; n = observed
    pixel count. Centring G first avoids the float32 cancellation of the raw-sums formula."""
    if n == 0:
        return np.zeros(len(num))
    vs = ss - np.sum(s1 * s1, axis=1) / n
    return ncc_from_sums(num, gg, np.maximum(vs, 0.0))


# ------------------------------------------------------------------------------------------------------------
# fast, exact on the lattice


def snap_poses(poses: np.ndarray, yaw_bin_deg: float, bev_m_per_px: float) -> np.ndarray:
    """The discretized poses `ncc_fast` evaluates: (N,3).

    yaw -> nearest multiple of yaw_bin_deg; position -> nearest point of the lattice R(yaw_snapped) @
    (bev_m_per_px * Z^2) anchored at the map-frame origin (one BEV pixel along the vehicle's forward/left
    axes), on which poses of one yaw are integer pixel shifts of each other's patches.
    """
    p = np.atleast_2d(np.asarray(poses, dtype=np.float64))
    k, ab = _lattice(p, yaw_bin_deg, bev_m_per_px)
    yaw = k * np.deg2rad(yaw_bin_deg)
    c, s = np.cos(yaw), np.sin(yaw)
    fwd, left = ab[:, 0] * bev_m_per_px, ab[:, 1] * bev_m_per_px
    return np.stack([c * fwd - s * left, s * fwd + c * left, yaw], axis=1)


def _lattice(p: np.ndarray, yaw_bin_deg: float, m: float) -> tuple[np.ndarray, np.ndarray]:
    """(N,) int yaw bin and (N,2) int lattice coordinates (a forward, b left)."""
    if yaw_bin_deg <= 0:
        raise ValueError(f"yaw_bin_deg must be > 0, got {yaw_bin_deg}")
    k = np.round(p[:, 2] / np.deg2rad(yaw_bin_deg)).astype(np.int64)
    yaw = k * np.deg2rad(yaw_bin_deg)
    c, s = np.cos(yaw), np.sin(yaw)
    a = np.round((c * p[:, 0] + s * p[:, 1]) / m).astype(np.int64)
    b = np.round((-s * p[:, 0] + c * p[:, 1]) / m).astype(np.int64)
    return k, np.stack([a, b], axis=1)


# Serial on purpose: inside the pipeline the 2 cores are shared with odometry and the U-Net, and numba's
# parallel barrier under oversubscription was measured 4x slower than one thread (123 ms vs 33 ms per frame).
@numba.njit(fastmath=True, cache=True)
def _shift_sums(win, gm, mk, dr, dc, nch, num, ss):  # pragma: no cover - numba
    """For each shift i: num[i] = sum G·m·W_i, ss[i] = sum m·W_i^2, W_i = win[dr_i:dr_i+H, dc_i:dc_i+W].

    win (Hw, Ww*C) float32 (channels interleaved along a row), gm = G·mask (H, W*C) float32, mk the mask
    repeated per channel (H, W*C) float32. Rows accumulate in float32 (contiguous, vectorized), the total in
    float64.
    """
    n = dr.shape[0]
    h, wc = gm.shape
    for i in range(n):
        a = 0.0
        b = 0.0
        r0 = dr[i]
        c0 = dc[i] * nch
        for r in range(h):
            row = win[r0 + r, c0 : c0 + wc]
            g = gm[r]
            m = mk[r]
            ra = np.float32(0.0)
            rb = np.float32(0.0)
            for k in range(wc):
                v = row[k]
                ra += g[k] * v
                rb += m[k] * v * v
            a += ra
            b += rb
        num[i] = a
        ss[i] = b


@numba.njit(fastmath=True, cache=True)
def _shift_masked_sums(win, mk, dr, dc, out):  # pragma: no cover - numba
    """out[i] = sum mask · win[dr_i:dr_i+H, dc_i:dc_i+W] for one channel: win (Hw, Ww), mk (H, W) float32."""
    n = dr.shape[0]
    h, w = mk.shape
    for i in range(n):
        a = 0.0
        r0 = dr[i]
        c0 = dc[i]
        for r in range(h):
            row = win[r0 + r, c0 : c0 + w]
            m = mk[r]
            ra = np.float32(0.0)
            for k in range(w):
                ra += m[k] * row[k]
            a += ra
        out[i] = a


def _shift_channel_sums(win: np.ndarray, mask: np.ndarray, dr: np.ndarray, dc: np.ndarray) -> np.ndarray:
    """(n, C) per-channel sums of mask · W over each shifted view (zero-mean option); win (Hw,Ww,C)."""
    out = np.empty((len(dr), win.shape[2]))
    for ch in range(win.shape[2]):
        _shift_masked_sums(np.ascontiguousarray(win[..., ch]), mask, dr, dc, out[:, ch])
    return out


@dataclass(frozen=True)
class _Bev:
    gm: np.ndarray  # (H, W*C) float32 G·mask, channels interleaved
    mk: np.ndarray  # (H, W*C) float32 mask per channel
    mask: np.ndarray  # (H, W) float32 mask
    nch: int
    gg: float  # sum of (G·mask)^2
    n_obs: int
    any_observed: bool
    shape: tuple[int, int]


def _centred(g: np.ndarray, observed: np.ndarray) -> np.ndarray:
    """(H,W,C) float32: G minus its per-channel mean over the observed pixels, 0 where unobserved."""
    mean = g[observed].astype(np.float64).mean(axis=0) if observed.any() else np.zeros(g.shape[2])
    return ((g - mean.astype(np.float32)) * observed[..., None]).astype(np.float32)


def _prepare_bev(bev: np.ndarray, observed: np.ndarray, zero_mean: bool = False) -> _Bev:
    g = as_hwc(bev)
    h, w, c = g.shape
    m = observed.astype(np.float32)
    if zero_mean:
        g = _centred(g, observed)
    gm = (g * m[..., None]).reshape(h, w * c)
    mk = np.repeat(m[..., None], c, axis=2).reshape(h, w * c)
    return _Bev(
        np.ascontiguousarray(gm),
        np.ascontiguousarray(mk),
        m,
        c,
        float(np.sum(gm.astype(np.float64) ** 2)),
        int(observed.sum()),
        bool(observed.any()),
        observed.shape,
    )


def _bin_window(
    raster: GeoRaster, k: int, ab: np.ndarray, yaw_bin_deg: float, m: float, shape: tuple[int, int]
):
    """Warp the window holding every patch of one yaw bin; returns (window (Hw,Ww,C), dr (n,), dc (n,)).

    With lattice coordinates (a, b), S_{a,b}(c, r) = S_{0,0}(c - b, r - a); the anchor (a0, b0) = (max a,
    max b) makes every shift dr = a0 - a, dc = b0 - b non-negative.
    """
    a0, b0 = int(ab[:, 0].max()), int(ab[:, 1].max())
    dr = (a0 - ab[:, 0]).astype(np.int64)
    dc = (b0 - ab[:, 1]).astype(np.int64)
    yaw = k * np.deg2rad(yaw_bin_deg)
    c, s = np.cos(yaw), np.sin(yaw)
    anchor = np.array([c * a0 * m - s * b0 * m, s * a0 * m + c * b0 * m, yaw])
    A = patch_affine(raster.canvas, anchor, shape, m)
    h, w = shape
    win = _warp(raster.pixels, A, w + int(dc.max()), h + int(dr.max()))
    return win, dr, dc


def ncc_fast(
    raster: GeoRaster,
    bev: np.ndarray,
    observed: np.ndarray,
    poses: np.ndarray,
    bev_m_per_px: float,
    yaw_bin_deg: float = 0.2,
    zero_mean: bool = False,
) -> np.ndarray:
    """Eq. 3 at `snap_poses(poses)`: one map warp per yaw bin, per-particle sums over shifted views.

    Same arguments and result as `ncc_reference` (evaluated at the snapped poses). Cost: one warp of about
    (H + spread) x (W + spread) pixels per occupied yaw bin plus 2·H·W·C multiply-adds per pose (plus H·W·C
    more with zero_mean).
    """
    p = check_inputs(raster, bev, observed, poses)
    pb = _prepare_bev(bev, observed, zero_mean)
    return _ncc_fast_prepared(raster, pb, p, bev_m_per_px, yaw_bin_deg, zero_mean)


def _ncc_fast_prepared(
    raster: GeoRaster, pb: _Bev, p: np.ndarray, m: float, yaw_bin_deg: float, zero_mean: bool = False
) -> np.ndarray:
    out = np.zeros(len(p))
    if not pb.any_observed:
        return out
    k, ab = _lattice(p, yaw_bin_deg, m)
    for kb in np.unique(k):
        sel = np.nonzero(k == kb)[0]
        win, dr, dc = _bin_window(raster, int(kb), ab[sel], yaw_bin_deg, m, pb.shape)
        num = np.empty(len(sel))
        ss = np.empty(len(sel))
        hw, ww, c = win.shape
        flat = win.reshape(hw, ww * c)
        _shift_sums(flat, pb.gm, pb.mk, dr, dc, pb.nch, num, ss)
        if zero_mean:
            s1 = _shift_channel_sums(win, pb.mask, dr, dc)
            out[sel] = _zncc_from_sums(num, ss, s1, pb.gg, pb.n_obs)
        else:
            out[sel] = ncc_from_sums(num, pb.gg, np.maximum(ss, 0.0))
    return out


# ------------------------------------------------------------------------------------------------------------
# dense scan (initialization)


def ncc_dense(
    raster: GeoRaster,
    bev: np.ndarray,
    observed: np.ndarray,
    center: np.ndarray,
    yaws_rad: np.ndarray,
    radius_px: int,
    bev_m_per_px: float,
    zero_mean: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 3 for every lattice pose within +-radius_px BEV pixels (along the vehicle axes) of `center`, per
    yaw.

    center: (2,) [x_m, y_m]; yaws_rad: (K,). Uses FFT correlation (cv2.matchTemplate, TM_CCORR) of the map
    window with G·mask (numerator) and of the channel-summed squared window with the mask (denominator).
    Returns (ncc (K, 2R+1, 2R+1) float64, poses (K, 2R+1, 2R+1, 3)): ncc[k, i, j] is the NCC at
    poses[k, i, j].
    """
    if radius_px < 0:
        raise ValueError(f"radius_px must be >= 0, got {radius_px}")
    yaws = np.atleast_1d(np.asarray(yaws_rad, dtype=np.float64))
    h, w = observed.shape
    m = bev_m_per_px
    g = _centred(as_hwc(bev), observed) if zero_mean else as_hwc(bev)
    gm = g * observed[..., None]
    mask = observed.astype(np.float32)
    gg = float(np.sum(gm.astype(np.float64) ** 2))
    n_obs = int(observed.sum())
    n = 2 * radius_px + 1
    ncc = np.zeros((len(yaws), n, n))
    poses = np.zeros((len(yaws), n, n, 3))
    for iy, yaw in enumerate(yaws):
        c, s = np.cos(yaw), np.sin(yaw)
        fwd0 = c * center[0] + s * center[1]
        left0 = -s * center[0] + c * center[1]
        # window pixel shift (dr, dc) = pose (fwd0 + (R - dr) m, left0 + (R - dc) m)
        anchor_fl = np.array([fwd0 + radius_px * m, left0 + radius_px * m])
        anchor = np.array([c * anchor_fl[0] - s * anchor_fl[1], s * anchor_fl[0] + c * anchor_fl[1], yaw])
        A = patch_affine(raster.canvas, anchor, (h, w), m)
        win = _warp(raster.pixels, A, w + 2 * radius_px, h + 2 * radius_px)
        num = cv2.matchTemplate(win, np.ascontiguousarray(gm), cv2.TM_CCORR).astype(np.float64)
        sq = np.ascontiguousarray(np.sum(win * win, axis=2))
        ss = cv2.matchTemplate(sq, mask, cv2.TM_CCORR).astype(np.float64)
        if zero_mean:
            s1 = np.stack(
                [
                    cv2.matchTemplate(np.ascontiguousarray(win[..., ch]), mask, cv2.TM_CCORR).ravel()
                    for ch in range(win.shape[2])
                ],
                axis=1,
            ).astype(np.float64)
            ncc[iy] = _zncc_from_sums(num.ravel(), ss.ravel(), s1, gg, n_obs).reshape(n, n)
        else:
            ncc[iy] = ncc_from_sums(num.ravel(), gg, np.maximum(ss.ravel(), 0.0)).reshape(n, n)
        d = np.arange(n)
        fwd = anchor_fl[0] - d[:, None] * m + 0 * d[None, :]
        left = anchor_fl[1] - d[None, :] * m + 0 * d[:, None]
        poses[iy, ..., 0] = c * fwd - s * left
        poses[iy, ..., 1] = s * fwd + c * left
        poses[iy, ..., 2] = yaw
    return ncc, poses


class NccMatcher:
    """Eq. 3 for many poses against one map.

    `method`: "fast" (yaw-binned lattice, `ncc_fast`) or "reference" (`ncc_reference`); `zero_mean`: the
    ZNCC option (not the paper's).
    """

    def __init__(
        self, raster: GeoRaster, method: str = "fast", yaw_bin_deg: float = 0.2, zero_mean: bool = False
    ) -> None:
        if method not in ("fast", "reference"):
            raise ValueError(f"NCC method must be 'fast' or 'reference', got {method!r}")
        self.raster = raster
        self.method = method
        self.yaw_bin_deg = yaw_bin_deg
        self.zero_mean = zero_mean

    def score(
        self, bev: np.ndarray, observed: np.ndarray, poses: np.ndarray, bev_m_per_px: float
    ) -> np.ndarray:
        """(N,) NCC of the BEV (H,W[,C]) with mask (H,W) at poses (N,3)."""
        if self.method == "reference":
            from simimap.reference import ncc_reference  # (it builds on this module's helpers)

            return ncc_reference(self.raster, bev, observed, poses, bev_m_per_px, self.zero_mean)
        return ncc_fast(self.raster, bev, observed, poses, bev_m_per_px, self.yaw_bin_deg, self.zero_mean)
