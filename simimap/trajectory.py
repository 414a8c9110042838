"""Trajectory files and plots: TUM format (`t x y z qx qy qz qw`, one pose a line, map frame) and a
Fig. 9-style comparison plot (GNSS truth solid black, odometry blue dashed, estimates red dashed / others).

Planar poses (N,3) [x_m, y_m, yaw_rad] are written with z = 0 (or a given z) and the yaw as a quaternion about
+z; reading returns positions (N,3), quaternions (N,4) [qx, qy, qz, qw] and the planar part.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TumTrajectory:
    """t_s (N,), xyz_m (N,3), quat_xyzw (N,4) in the map frame."""

    t_s: np.ndarray
    xyz_m: np.ndarray
    quat_xyzw: np.ndarray

    def yaw_rad(self) -> np.ndarray:
        """(N,) yaw of each orientation (heading of the rotated x axis projected on the ground plane)."""
        x, y, z, w = self.quat_xyzw.T
        return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))

    def xy_yaw(self) -> np.ndarray:
        """(N,3) [x_m, y_m, yaw_rad]."""
        return np.column_stack([self.xyz_m[:, :2], self.yaw_rad()])


def yaw_to_quat(yaw_rad: np.ndarray) -> np.ndarray:
    """(N,) yaw -> (N,4) [qx, qy, qz, qw] rotations about +z."""
    h = 0.5 * np.asarray(yaw_rad, dtype=np.float64)
    z = np.zeros_like(h)
    return np.stack([z, z, np.sin(h), np.cos(h)], axis=-1)


def write_tum(path: Path | str, t_s: np.ndarray, xy_yaw: np.ndarray, z_m: np.ndarray | float = 0.0) -> Path:
    """Write planar poses (N,3) [x_m, y_m, yaw_rad] at times t_s (N,) as a TUM file; returns the path."""
    t = np.asarray(t_s, dtype=np.float64)
    p = np.asarray(xy_yaw, dtype=np.float64).reshape(-1, 3)
    if t.shape != (len(p),):
        raise ValueError(f"t_s has shape {t.shape} but there are {len(p)} poses: give one time per pose")
    z = np.broadcast_to(np.asarray(z_m, dtype=np.float64), t.shape)
    q = yaw_to_quat(p[:, 2])
    rows = np.column_stack([t, p[:, 0], p[:, 1], z, q])
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, rows, fmt=["%.6f"] + ["%.6f"] * 3 + ["%.9f"] * 4, header="t x y z qx qy qz qw")
    return path


def read_tum(path: Path | str) -> TumTrajectory:
    """Read a TUM file (comment lines start with '#')."""
    path = Path(path)
    try:
        a = np.loadtxt(path, comments="#", ndmin=2)
    except (OSError, ValueError) as e:
        raise ValueError(f"cannot read TUM trajectory {path}: {e}") from e
    if a.size == 0:
        a = np.zeros((0, 8))
    if a.shape[1] != 8:
        raise ValueError(f"{path}: TUM lines need 8 columns (t x y z qx qy qz qw), found {a.shape[1]}")
    return TumTrajectory(a[:, 0], a[:, 1:4], a[:, 4:8])


def plot_trajectories(
    path: Path | str,
    truth_xy: np.ndarray | None,
    estimates_xy: Mapping[str, np.ndarray],
    odometry_xy: np.ndarray | None = None,
    route_xy: np.ndarray | None = None,
    title: str = "",
    background=None,
) -> Path:
    """Fig. 9-style plot to a PNG: GNSS truth (solid black), odometry (blue dashed), each estimate (red dashed
    for the first, then other colours, dash-dot), optional planned route (light grey) and map background.

    All inputs are (N,2) map metres. `background`: an optional GeoRaster drawn under the curves (north-up).
    Draws on an Agg canvas without pyplot (no display, no global matplotlib state).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7.0, 7.0), dpi=120)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    if background is not None:
        c = background.canvas
        img = background.pixels
        ax.imshow(
            img,
            extent=(c.x_min_m, c.x_max_m, c.y_min_m, c.y_max_m),
            cmap="gray",
            alpha=0.6,
            interpolation="bilinear",
        )
    if route_xy is not None and len(route_xy):
        ax.plot(route_xy[:, 0], route_xy[:, 1], "-", color="0.75", lw=4, label="planned route", zorder=1)
    if truth_xy is not None and len(truth_xy):
        ax.plot(truth_xy[:, 0], truth_xy[:, 1], "-", color="black", lw=1.6, label="GNSS (truth)", zorder=2)
    if odometry_xy is not None and len(odometry_xy):
        ax.plot(
            odometry_xy[:, 0], odometry_xy[:, 1], "--", color="tab:blue", lw=1.3, label="odometry", zorder=3
        )
    styles: Sequence[tuple[str, str]] = [
        ("--", "tab:red"),
        ("-.", "tab:green"),
        ("-.", "tab:purple"),
        (":", "tab:orange"),
        (":", "tab:brown"),
    ]
    for i, (name, xy) in enumerate(estimates_xy.items()):
        ls, col = styles[i % len(styles)]
        if len(xy):
            ax.plot(xy[:, 0], xy[:, 1], ls, color=col, lw=1.3, label=name, zorder=4 + i)
    start = truth_xy if truth_xy is not None and len(truth_xy) else None
    if start is not None:
        ax.plot(*start[0], "o", color="black", ms=5, zorder=10)
    curves = [c for c in (truth_xy, odometry_xy, *estimates_xy.values()) if c is not None and len(c)]
    if curves:
        allxy = np.concatenate([np.asarray(c)[:, :2] for c in curves])
        lo, hi = allxy.min(axis=0), allxy.max(axis=0)
        pad = 0.05 * float(np.max(hi - lo)) + 5.0
        ax.set_xlim(lo[0] - pad, hi[0] + pad)
        ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    if title:
        ax.set_title(title)
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.legend(loc="best", fontsize=8)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight")
    return path
