"""Global path alignment (paper §III-D-2): register the recent estimated trajectory to the planned path.

Both are rendered as white curves of uniform pixel width on black (`render_polyline`) on one north-up canvas;
for each rotation on a small grid (about the trajectory window's centroid) the trajectory image is correlated
with the path image over all translations (FFT), and the (rotation, translation) with the largest overlap
is the correction (with a sub-pixel parabolic refinement of the peak). Both images are slightly blurred so
that the overlap decays smoothly with the offset rather than dropping to zero one line-width away.

Degenerate geometry: along a straight segment the overlap does not change with a shift along the segment, so
the translation along it is unobservable. The peak's curvature (Hessian of the overlap surface) tells: if the
weaker principal curvature is below `degenerate_ratio` times the stronger one, only the translation component
along the strong (cross-track) direction is applied.

The matcher runs every `interval_s` seconds of estimates; a correction is applied only if it raises the
overlap by `min_gain` over the uncorrected pose and stays inside the search window.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np
from pydantic import Field
from scipy.spatial import cKDTree

from simimap.config import Config
from simimap.geo import MapCanvas
from simimap.types import Pose2, wrap_angle

log = logging.getLogger(__name__)


class PathMatchingConfig(Config):
    enabled: bool = True
    interval_s: float = Field(2.0, gt=0.0)  # run every this many seconds (the paper: "fixed intervals")
    window_m: float = Field(150.0, gt=5.0)  # length of recent estimated trajectory to align
    min_window_m: float = Field(30.0, ge=0.0)  # do nothing until the trajectory is this long
    m_per_px: float = Field(0.5, gt=0.01)  # rendering resolution
    line_width_px: int = Field(4, ge=1, le=50)  # uniform curve width
    blur_px: float = Field(2.0, ge=0.0)  # Gaussian sigma applied to both renderings
    max_rotation_deg: float = Field(2.0, ge=0.0, le=45.0)
    rotation_step_deg: float = Field(0.25, gt=0.0)
    max_translation_m: float = Field(8.0, gt=0.0)
    route_margin_m: float = Field(20.0, ge=0.0)  # route points within window + this are rendered
    degenerate_ratio: float = Field(0.15, ge=0.0, le=1.0)
    # the same ratio on the window's rigid (x, y, yaw) lateral information (observable_motion): a correction's
    # part that the window's shape cannot see (a slide along a straight or along one circular arc) is not applied
    rigid_degeneracy: bool = False
    min_gain: float = Field(0.02, ge=0.0)  # relative overlap increase needed to apply a correction
    gain: float = Field(1.0, gt=0.0, le=1.0)  # fraction of the found correction applied
    # the planned route's stated lateral accuracy against the driven path (1 sigma, m) and the length over which
    # that error stays alike (m, the std of a Gaussian autocorrelation kernel: a person's clicking error drifts
    # slowly along the trail). 0 = exact (the paper: the full correction); else the correction is a measurement
    # with the covariance the window's shape gives it (route_covariance: along a straight the route says little
    # along the track), fused with the filter's own (fused_with_filter). Off by default: with 0.8 m and 0.2 m
    # SimiMapPose was worse on every tuning drive it holds on (session 15, benchmarks/README.md)
    route_error_std_m: float = Field(0.0, ge=0.0, le=50.0)
    route_error_correlation_m: float = Field(30.0, gt=0.0, le=5000.0)
    tie_tolerance: float = Field(0.003, ge=0.0)  # shifts scoring within this fraction of the best are ties
    # estimates with a larger 1-sigma position spread restart the window
    max_std_m: float = Field(1.0, gt=0.0)
    # "estimate": the window is the filter's past estimates (the paper); "odometry": the odometry's path over
    # the window, placed at the current estimate (rigid, free of the filter's jitter and convergence history, so an
    # estimate that has slid off the route moves the whole window and is corrected). "odometry" is the default
    # since session 14, chosen on the tuning worlds (benchmarks/README.md: SimiMapPose better on 3 of 5 drives,
    # equal on one, 0.04 m worse on one)
    trajectory_source: Literal["estimate", "odometry"] = "odometry"
    # re-anchoring: while the estimate lies farther than reanchor_route_distance_m from the route, the fits search
    # +-reanchor_translation_m and +-reanchor_rotation_deg (a filter that walked off its route in its first seconds
    # lies beyond the usual search's reach and every fit is refused on its edge; the odometry's window refitted
    # wider brings it back). 5 m: a vehicle on its trail lies within the trail's half width plus the route's
    # clicking error of it. The default since session 16, chosen on the ten tuning worlds (benchmarks/README.md:
    # SimiMapPose's two divergences there gone, never worse); 0: off (the paper preset)
    reanchor_route_distance_m: float = Field(5.0, ge=0.0)
    reanchor_translation_m: float = Field(25.0, gt=0.0)
    reanchor_rotation_deg: float = Field(5.0, ge=0.0, le=45.0)
    # the wide rotation only on a window at least this long (m); a shorter one gets the wide translation with the
    # usual rotation. The rendered line (line_width_px * m_per_px = 2 m) over a window of length L resolves its
    # rotation to about 2 m / L, 1.1 deg over 100 m but 3 deg over 40 m: on test world 90009 a 38 m, nearly straight
    # window let the +-5 deg search turn a filter 2.6 deg off to 7.3 deg off, and it diverged (session 17). 100 m
    # guards against that, but on the fourteen tuning worlds it never helped and cost SimiMapPose 0.68 m on 60004
    # (benchmarks/README.md), so it is off (0) by default until a tuning world shows the failure
    reanchor_min_window_m: float = Field(0.0, ge=0.0)


@dataclass(frozen=True)
class PathCorrection:
    """Rigid correction p' = R(dyaw) (p - center) + center + t, yaw' = yaw + dyaw (map frame, metres/rad)."""

    dyaw_rad: float
    center_xy_m: np.ndarray  # (2,)
    t_xy_m: np.ndarray  # (2,)
    score_before: float
    score_after: float
    degenerate: bool
    # (3,3) covariance of (t_x, t_y, dyaw) from the route's stated error (route_covariance); None: an exact route
    route_cov: np.ndarray | None = None

    def apply_xy(self, xy: np.ndarray) -> np.ndarray:
        """(N,2) -> (N,2)."""
        c, s = np.cos(self.dyaw_rad), np.sin(self.dyaw_rad)
        d = np.asarray(xy, float) - self.center_xy_m
        return (
            np.stack([c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1]], axis=1)
            + self.center_xy_m
            + self.t_xy_m
        )

    def apply_to_particles(self, particles: np.ndarray) -> np.ndarray:
        """(N,3) [x, y, yaw] -> (N,3) corrected copy."""
        out = np.array(particles, dtype=np.float64, copy=True)
        out[:, :2] = self.apply_xy(out[:, :2])
        out[:, 2] = wrap_angle(out[:, 2] + self.dyaw_rad)
        return out

    def apply_to_pose(self, pose: Pose2) -> Pose2:
        return Pose2.from_array(self.apply_to_particles(pose.as_array()[None])[0])


def route_covariance(traj_xy_m: np.ndarray, center_xy_m: np.ndarray, std_m: float, correlation_m: float,
                     counted: float = 1.0) -> np.ndarray:
    """(3,3) covariance of the rigid fit (t_x, t_y, dyaw about center_xy_m) of the window (N,2) to a route whose
    lateral error has std std_m, alike over correlation_m: the fit's information is that of least squares on the
    lateral offsets (each segment's normal n and lever n . J (p - c) for the rotation), counted once per
    correlation length (the errors of a Gaussian kernel of std l repeat over 2 sqrt(pi) l), times `counted` (the
    window's share not counted by an earlier fit). A straight window gives no information along itself: that
    direction's variance is vast, and a fusion leaves it to the filter."""
    info = counted * _lateral_information(traj_xy_m, center_xy_m) / (std_m**2 * 2.0 * np.sqrt(np.pi) * correlation_m)
    return np.linalg.inv(info + 1e-9 * np.eye(3))


def _lateral_information(traj_xy_m: np.ndarray, center_xy_m: np.ndarray) -> np.ndarray:
    """(3,3) sum over the window's (N,2) segments of length x g g^T, g = d(lateral offset)/d(t_x, t_y, dyaw about
    center_xy_m): each segment's normal n and lever n . J (p - c). Units m, m, rad; per metre of unit error."""
    seg = np.diff(np.asarray(traj_xy_m, float), axis=0)
    ds = np.hypot(seg[:, 0], seg[:, 1])
    keep = ds > 1e-9
    seg, ds = seg[keep], ds[keep]
    mid = (np.asarray(traj_xy_m, float)[:-1][keep] + seg / 2) - center_xy_m
    normal = np.stack([-seg[:, 1], seg[:, 0]], axis=1) / ds[:, None]
    g = np.stack([normal[:, 0], normal[:, 1], normal[:, 1] * mid[:, 0] - normal[:, 0] * mid[:, 1]], axis=1)
    return (g * ds[:, None]).T @ g


def observable_motion(traj_xy_m: np.ndarray, center_xy_m: np.ndarray, t_xy_m: np.ndarray, dyaw_rad: float,
                      ratio: float) -> tuple[np.ndarray, float, bool]:
    """The part of a rigid correction (t_xy_m about center_xy_m, dyaw_rad) that the window's shape can see, as
    (t (2,), dyaw, degenerate). A route constrains a window only across itself: a straight window cannot tell a
    slide along itself, a window on one circular arc cannot tell a turn about the arc's centre (it slides along
    itself too). The window's lateral information (the rotation scaled by the window's RMS radius, so that all
    three read in metres) has one eigenvalue per rigid motion; the motions whose eigenvalue is under `ratio`
    times the largest are taken out of the correction (the same rule as the overlap peak's, in 3 DoF)."""
    d = np.asarray(traj_xy_m, float) - center_xy_m
    radius_m = max(float(np.sqrt(np.mean(np.sum(d**2, axis=1)))), 1e-6)
    scale = np.array([1.0, 1.0, radius_m])
    info = _lateral_information(traj_xy_m, center_xy_m) / np.outer(scale, scale)
    ev, vec = np.linalg.eigh(info)
    seen = vec[:, ev >= ratio * ev[-1]]
    xi = seen @ (seen.T @ (np.array([t_xy_m[0], t_xy_m[1], dyaw_rad]) * scale)) / scale
    return xi[:2], float(xi[2]), bool(seen.shape[1] < 3)


def fused_with_filter(corr: PathCorrection, pose: Pose2, filter_cov: np.ndarray) -> PathCorrection:
    """The correction read as a measurement of the pose (its displacement of `pose`, covariance from
    corr.route_cov) fused with the filter's (3,3) covariance of (x, y, yaw) against the map the route was drawn
    on: the Kalman update, as a rigid move about the pose. A confident filter moves little; a direction the
    window cannot see (along a straight) moves not at all. An exact route (route_cov None): the correction."""
    if corr.route_cov is None:
        return corr
    r = np.array([pose.x_m, pose.y_m]) - corr.center_xy_m
    lever = np.array([[1.0, 0.0, -r[1]], [0.0, 1.0, r[0]], [0.0, 0.0, 1.0]])  # (t, dyaw) -> the pose's move
    z = lever @ np.array([*corr.t_xy_m, corr.dyaw_rad])
    P = np.asarray(filter_cov, float)
    gain = P @ np.linalg.inv(P + lever @ corr.route_cov @ lever.T)
    move = gain @ z
    return dataclasses.replace(corr, dyaw_rad=float(move[2]), center_xy_m=np.array([pose.x_m, pose.y_m]),
                               t_xy_m=move[:2])


def render_polyline(xy_m: np.ndarray, canvas: MapCanvas, width_px: int) -> np.ndarray:
    """(H,W) float32 image: the polyline (N,2 map metres) drawn white (1.0) on black, `width_px` pixels wide.

    The width is uniform over slopes: a 1-pixel centre line, then every pixel whose distance to it is
    below width_px / 2 (Euclidean distance transform); OpenCV's thick lines come out wider than asked.
    """
    line = np.zeros(canvas.shape, np.uint8)
    if len(xy_m) >= 2:
        px = np.round(canvas.map_to_px(np.asarray(xy_m, float)) * 16).astype(np.int32)
        cv2.polylines(line, [px.reshape(-1, 1, 2)], False, 1, 1, cv2.LINE_8, 4)
    if width_px <= 1 or not line.any():
        return line.astype(np.float32)
    dist = cv2.distanceTransform(1 - line, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return (dist < width_px / 2.0).astype(np.float32)


def _length_m(xy: np.ndarray) -> float:
    """Arc length of a polyline (N,2), metres."""
    return float(np.sum(np.linalg.norm(np.diff(xy, axis=0), axis=1))) if len(xy) >= 2 else 0.0


def odometry_path_at(pose: Pose2, odom_poses: list[Pose2]) -> np.ndarray:
    """(N,2) map metres: the odometry's path (its poses, oldest first) placed rigidly so that its last pose lies at
    `pose` (trajectory_source="odometry")."""
    now = odom_poses[-1]
    return np.array([[q.x_m, q.y_m] for q in (pose.compose(now.between(o)) for o in odom_poses)])


def _trim_window(xy: np.ndarray, window_m: float) -> np.ndarray:
    """The last `window_m` of arc length of a polyline (N,2)."""
    if len(xy) < 2:
        return xy
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    tail = np.concatenate([[0.0], np.cumsum(seg[::-1])])
    n = int(np.searchsorted(tail, window_m)) + 1
    return xy[-min(n, len(xy)) :]


def densify_polyline(xy: np.ndarray, step_m: float) -> np.ndarray:
    """(N,2) polyline -> points every step_m along it from its first vertex (the last vertex not included)."""
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return xy[:1]
    q = np.arange(0.0, s[-1], step_m)
    return np.stack([np.interp(q, s, xy[:, 0]), np.interp(q, s, xy[:, 1])], axis=1)


def _parabolic(a: float, b: float, c: float) -> float:
    den = a - 2 * b + c
    return 0.0 if abs(den) < 1e-12 else float(np.clip(0.5 * (a - c) / den, -0.5, 0.5))


def align_trajectory(
    trajectory_xy_m: np.ndarray, route_xy_m: np.ndarray, cfg: PathMatchingConfig
) -> PathCorrection:
    """Rotation + translation that best overlay the trajectory (N,2) on the route (M,2), both map metres.

    The route is rendered only near the trajectory. Returns the correction (possibly the identity).
    """
    traj = np.asarray(trajectory_xy_m, float)
    route = np.asarray(route_xy_m, float)
    if len(traj) < 2 or len(route) < 2:
        raise ValueError(f"need at least 2 trajectory and 2 route points, got {len(traj)} and {len(route)}")
    center = traj.mean(axis=0)
    canvas = _canvas_around(traj, center, cfg)
    P = np.fft.rfft2(_render_route_near(route, traj, canvas, cfg))
    rotations, score, th, win, base_score = _search(traj, center, P, canvas, cfg)
    identity = PathCorrection(0.0, center, np.zeros(2), base_score, base_score, False)
    if not np.isfinite(score) or win is None:
        return identity
    max_shift = int(np.ceil(cfg.max_translation_m / cfg.m_per_px))
    t, degenerate, on_edge = _refine_peak(win, score, max_shift, cfg)
    if on_edge and not degenerate:
        log.debug("path matching: peak on the search window's edge, no correction")
        return identity
    if len(rotations) > 1 and abs(th) >= rotations[-1] - 1e-12:
        log.debug("path matching: best rotation on the search range's edge, no correction")
        return identity
    if score < base_score * (1.0 + cfg.min_gain):
        return identity
    if cfg.rigid_degeneracy:
        t, th, weak = observable_motion(traj, center, t, th, cfg.degenerate_ratio)
        degenerate = degenerate or weak
    return PathCorrection(float(th) * cfg.gain, center, t * cfg.gain, base_score, score, degenerate)


def _canvas_around(traj: np.ndarray, center: np.ndarray, cfg: PathMatchingConfig) -> MapCanvas:
    """The canvas over the trajectory (N,2) padded by the largest shift a rotation or translation of the
    search can give, plus the line width and the blur."""
    m = cfg.m_per_px
    reach = float(np.max(np.linalg.norm(traj - center, axis=1)))
    pad = (
        cfg.max_translation_m
        + reach * np.deg2rad(cfg.max_rotation_deg)
        + 2 * cfg.line_width_px * m
        + 3 * cfg.blur_px * m
    )
    return MapCanvas.covering(traj.min(0) - pad, traj.max(0) + pad, cfg.m_per_px)


def _render_route_near(
    route: np.ndarray, traj: np.ndarray, canvas: MapCanvas, cfg: PathMatchingConfig
) -> np.ndarray:
    """(H,W) float32 blurred rendering of the planned path near the window: the points of the densified route
    (M,2) within the window's reach of a trajectory point (N,2)."""
    dense = densify_polyline(route, cfg.m_per_px)
    near = cKDTree(traj).query(dense, distance_upper_bound=cfg.max_translation_m + cfg.route_margin_m)[0]
    keep = np.isfinite(near)
    path_img = np.zeros(canvas.shape, np.float32)
    # draw each contiguous run of kept points separately (a gap must not become a chord)
    idx = np.nonzero(keep)[0]
    if len(idx):
        runs = np.split(idx, np.nonzero(np.diff(idx) > 1)[0] + 1)
        for r in runs:
            path_img = np.maximum(path_img, render_polyline(dense[r], canvas, cfg.line_width_px))
    if cfg.blur_px > 0:
        path_img = cv2.GaussianBlur(path_img, (0, 0), cfg.blur_px)
    return path_img


def _search(
    traj: np.ndarray, center: np.ndarray, P: np.ndarray, canvas: MapCanvas, cfg: PathMatchingConfig
) -> tuple[np.ndarray, float, float, np.ndarray | None, float]:
    """For each rotation of the grid (about `center`), the FFT correlation of the rotated trajectory's rendering
    with the path's spectrum `P` over the shifts of the search window. Returns (rotations (R,) rad, best score,
    its rotation rad, its (2S+1,2S+1) correlation window (None: no finite score), the score of the identity)."""
    h, w = canvas.shape
    max_shift = int(np.ceil(cfg.max_translation_m / cfg.m_per_px))  # search window half-size, px
    steps = max(int(round(cfg.max_rotation_deg / cfg.rotation_step_deg)), 0)
    rotations = np.deg2rad(cfg.rotation_step_deg) * np.arange(-steps, steps + 1)
    best = (-np.inf, 0.0, None)
    base_score = 0.0
    for th in rotations:
        c, s = np.cos(th), np.sin(th)
        d = traj - center
        rt = np.stack([c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1]], axis=1) + center
        t_img = render_polyline(rt, canvas, cfg.line_width_px)
        if cfg.blur_px > 0:
            t_img = cv2.GaussianBlur(t_img, (0, 0), cfg.blur_px)
        norm = float(np.sum(t_img * t_img)) + 1e-12
        # corr[dr, dc] = sum_x path(x + (dr, dc)) * traj(x): the overlap after shifting the trajectory
        # by (dr, dc)
        corr = np.fft.irfft2(P * np.conj(np.fft.rfft2(t_img)), s=(h, w)) / norm
        win = np.roll(np.roll(corr, max_shift, 0), max_shift, 1)[: 2 * max_shift + 1, : 2 * max_shift + 1]
        if th == 0.0:
            base_score = float(win[max_shift, max_shift])
        k = int(np.argmax(win))
        if win.flat[k] > best[0]:
            best = (float(win.flat[k]), float(th), win)
    return rotations, best[0], best[1], best[2], base_score


def _refine_peak(
    win: np.ndarray, score: float, max_shift: int, cfg: PathMatchingConfig
) -> tuple[np.ndarray, bool, bool]:
    """The translation (2,) map metres of the best shift in the correlation window (2S+1,2S+1) (zero shift at
    (S, S), S = `max_shift` px), refined to sub-pixel, with only its cross-track component where the peak is
    degenerate (a ridge along a straight segment). Returns (t, degenerate, on the window's edge)."""
    m = cfg.m_per_px
    n = win.shape[0]
    # Among (nearly) equally good shifts - a ridge along a straight segment - take the smallest: a shift the
    # geometry cannot tell apart from zero is not applied.
    near = np.argwhere(win >= score - cfg.tie_tolerance * abs(score))
    i, j = near[np.argmin(np.sum((near - max_shift) ** 2, axis=1))]
    on_edge = i in (0, n - 1) or j in (0, n - 1)
    di = _parabolic(win[i - 1, j], win[i, j], win[i + 1, j]) if 0 < i < n - 1 else 0.0
    dj = _parabolic(win[i, j - 1], win[i, j], win[i, j + 1]) if 0 < j < n - 1 else 0.0
    dr, dc = (i + di - max_shift), (j + dj - max_shift)
    t = np.array([dc * m, -dr * m])  # +col = east, +row = south
    degenerate = False
    if 0 < i < n - 1 and 0 < j < n - 1:
        hrr = win[i + 1, j] - 2 * win[i, j] + win[i - 1, j]
        hcc = win[i, j + 1] - 2 * win[i, j] + win[i, j - 1]
        hrc = 0.25 * (win[i + 1, j + 1] - win[i + 1, j - 1] - win[i - 1, j + 1] + win[i - 1, j - 1])
        # Hessian in map axes (x = col, y = -row)
        H = -np.array([[hcc, -hrc], [-hrc, hrr]])
        ev, evec = np.linalg.eigh(H)
        if ev[1] > 0 and ev[0] < cfg.degenerate_ratio * ev[1]:
            degenerate = True
            strong = evec[:, 1]
            t = strong * float(strong @ t)  # keep only the well-constrained (cross-track) component
    return t, degenerate, on_edge


def fit_window(
    xy_m: np.ndarray, route_xy_m: np.ndarray, cfg: PathMatchingConfig
) -> tuple[PathCorrection, np.ndarray] | None:
    """The correction that aligns the last cfg.window_m of a trajectory (N,2 map metres, oldest first) to the route,
    with the window it used; None while the window is shorter than cfg.min_window_m (or under 3 points). The
    correction may be the identity (no better placement found)."""
    traj = _trim_window(xy_m, cfg.window_m)
    if len(traj) < 3 or _length_m(traj) < cfg.min_window_m:
        return None
    return align_trajectory(traj, route_xy_m, cfg), traj


class PathMatcher:
    """Keeps the estimated trajectory and aligns its recent window to the planned route every interval_s."""

    def __init__(self, route_xy_m: np.ndarray, cfg: PathMatchingConfig) -> None:
        route = np.asarray(route_xy_m, float)
        if route.ndim != 2 or route.shape[1] != 2 or len(route) < 2:
            raise ValueError(f"planned route must be (N>=2, 2) map metres, got shape {route.shape}")
        self.route = route
        self.cfg = cfg
        self._wide_short_cfg = cfg.model_copy(update={"max_translation_m": cfg.reanchor_translation_m})
        self._wide_cfg = self._wide_short_cfg.model_copy(update={"max_rotation_deg": cfg.reanchor_rotation_deg})
        self.reset()

    def reset(self) -> None:
        self._t: list[float] = []
        self._xy: list[np.ndarray] = []
        self._odom: list[Pose2] = []
        self._t_last = -np.inf
        self.corrections: list[PathCorrection] = []

    def update(
        self, t_s: float, pose: Pose2, trusted: bool = True, odom_pose: Pose2 | None = None,
        route_distance_m: float = 0.0,
    ) -> PathCorrection | None:
        """Record the estimate (and the odometry-frame pose, needed for trajectory_source="odometry"); every
        interval_s return a non-identity correction (or None). `route_distance_m`: the estimate's distance from
        the route (m); beyond cfg.reanchor_route_distance_m the fit searches wider (re-anchoring).

        `trusted=False` (e.g. a filter that has not converged) discards the history: a window that still holds
        the initial, metres-off estimates would be bent, not moved, onto the route.
        """
        use_odom = self.cfg.trajectory_source == "odometry"
        if use_odom and odom_pose is None:
            raise ValueError('trajectory_source="odometry" needs odom_pose in every PathMatcher.update call')
        if not trusted:
            self._t.clear()
            self._xy.clear()
            self._odom.clear()
            return None
        self._t.append(float(t_s))
        self._xy.append(np.array([pose.x_m, pose.y_m]))
        if use_odom:
            self._odom.append(odom_pose)
        if self._t_last == -np.inf:
            self._t_last = float(t_s)
        if t_s - self._t_last < self.cfg.interval_s:
            return None
        new = np.asarray(self._t) > self._t_last  # driven since the last fit (the window's part not yet counted)
        self._t_last = float(t_s)
        if use_odom:
            xy = odometry_path_at(pose, self._odom)
        else:
            xy = np.asarray(self._xy)
        cfg = self.cfg
        if 0.0 < cfg.reanchor_route_distance_m < route_distance_m:  # re-anchoring
            long = _length_m(_trim_window(xy, cfg.window_m)) >= cfg.reanchor_min_window_m
            cfg = self._wide_cfg if long else self._wide_short_cfg
        fit = fit_window(xy, self.route, cfg)
        if fit is None:
            return None
        corr, traj = fit
        if corr.dyaw_rad == 0.0 and not np.any(corr.t_xy_m):
            return None
        if self.cfg.route_error_std_m > 0:
            length_m = _length_m(traj)
            fresh = xy[max(int(np.argmax(new)) - 1, 0):] if new.any() else xy[-1:]
            counted = min(_length_m(fresh) / length_m, 1.0)
            corr = dataclasses.replace(corr, route_cov=route_covariance(
                traj, corr.center_xy_m, self.cfg.route_error_std_m, self.cfg.route_error_correlation_m,
                max(counted, 1e-3)))
        self.corrections.append(corr)
        log.debug(
            "path matching at t=%.1f s: dyaw %.2f deg, t (%.2f, %.2f) m, degenerate %s",
            t_s,
            np.rad2deg(corr.dyaw_rad),
            *corr.t_xy_m,
            corr.degenerate,
        )
        return corr

    def apply_to_history(self, corr: PathCorrection) -> None:
        """Move the stored estimates with the correction (so the next window does not re-count it)."""
        if self._xy:
            self._xy = list(corr.apply_xy(np.asarray(self._xy)))
