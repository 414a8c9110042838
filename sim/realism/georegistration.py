"""Georegistration error of the prior map: the satellite image is not where its georeference says it is.

Commercial imagery without ground control is misplaced by metres (WorldView-3: about 3.5 m CE90 without ground
control, DigitalGlobe's WorldView-3 datasheet; Google Earth: 0.1-2.7 m over Montreal, Goudarzi & Landry 2017,
and about 10 m RMSE over rural Tamaulipas, Paredes-Hernandez et al. 2013): a global offset (the sensor's
pointing and ephemeris error) plus a smooth warp over the scene (the DEM and the attitude's slow drift). The error is
modelled as a displacement field d(q) = (dx, dy) metres over the map canvas; `warp_raster` moves the image by
it while the GeoRaster keeps claiming the true georeference, and that claim is the error. A misregistered-map
fault (a known offset and rotation, sim.faults) uses the same mechanism on top of the map's own field:
`own.then(rigid_displacement(...))` (a ComposedDisplacement).

Convention: d(q) is given at the position q where a feature *appears* in the warped image; the feature truly lies
at q - d(q). This makes `warp_raster` exact (one inverse look-up per output pixel) and, for a rigid motion, the
displacement of every feature is exactly d at its displayed position.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from sim.realism.map_config import GeoregistrationConfig
from simimap.geo import CE90_PER_SIGMA, GeoRaster, MapCanvas

WARP_MODES = 6  # sinusoidal modes per axis: enough to look random, few enough to stay smooth


@dataclass(frozen=True)
class Displacement:
    """A smooth displacement field over the map frame: rigid part (offset, rotation about a centre) plus a sum
    of sinusoidal modes. Evaluate with `at(xy)` (points) or `on_canvas(canvas)` (raster)."""

    offset_xy_m: np.ndarray  # (2,) metres
    rotation_rad: float
    center_xy_m: np.ndarray  # (2,) rotation centre, map metres
    wavevec_rad_m: np.ndarray  # (K,2) spatial angular frequencies (rad/m)
    phase_rad: np.ndarray  # (K,2) phase per mode and axis
    amp_m: np.ndarray  # (K,2) amplitude per mode and axis (m)

    def at(self, xy_map_m: np.ndarray) -> np.ndarray:
        """(...,2) displacement (dx east, dy north) in metres at (...,2) map points (displayed positions)."""
        q = np.asarray(xy_map_m, dtype=np.float64)
        c, s = math.cos(self.rotation_rad), math.sin(self.rotation_rad)
        r = q - self.center_xy_m
        # the feature shown at q truly lies at p = centre + R(-theta)(q - centre); d = q - p
        p = np.stack([c * r[..., 0] + s * r[..., 1], -s * r[..., 0] + c * r[..., 1]], axis=-1) + self.center_xy_m
        d = q - p + self.offset_xy_m
        if len(self.amp_m):
            arg = q @ self.wavevec_rad_m.T  # (...,K)
            d = d + np.stack(
                [np.cos(arg + self.phase_rad[:, a]) @ self.amp_m[:, a] for a in range(2)], axis=-1
            )
        return d

    @property
    def modes(self) -> int:
        """Sinusoidal modes evaluated per point (sizes on_canvas's strips)."""
        return len(self.amp_m)

    def on_canvas(self, canvas: MapCanvas) -> np.ndarray:
        """(H,W,2) float32 displacement (dx, dy) metres at every pixel centre of `canvas`."""
        return _on_canvas(self, canvas)

    def then(self, other: Displacement) -> ComposedDisplacement:
        """This map misregistered once more by `other` (a fault on top of the map's own error)."""
        return ComposedDisplacement(self, other)


@dataclass(frozen=True)
class ComposedDisplacement:
    """A map misregistered by `first` (its own georegistration error), then by `then` (an injected fault,
    sim.faults): the feature truly at p appears at q1 with q1 - d1(q1) = p, then at q with q - d2(q) = q1, so
    d(q) = d2(q) + d1(q - d2(q)), exactly. Same interface as Displacement (at, on_canvas)."""

    first: Displacement | ComposedDisplacement
    second: Displacement

    @property
    def modes(self) -> int:
        return self.first.modes + self.second.modes

    def at(self, xy_map_m: np.ndarray) -> np.ndarray:
        """(...,2) displacement (dx east, dy north) in metres at (...,2) map points (displayed positions)."""
        d2 = self.second.at(xy_map_m)
        return d2 + self.first.at(np.asarray(xy_map_m, dtype=np.float64) - d2)

    def on_canvas(self, canvas: MapCanvas) -> np.ndarray:
        """(H,W,2) float32 displacement (dx, dy) metres at every pixel centre of `canvas`."""
        return _on_canvas(self, canvas)


def _on_canvas(field: Displacement | ComposedDisplacement, canvas: MapCanvas) -> np.ndarray:
    """(H,W,2) float32 field.at() at every pixel centre of `canvas`, in row strips, so that a large canvas needs no
    (H,W,K) temporary."""
    xs, ys = canvas.pixel_centers_map_m()
    out = np.empty((*canvas.shape, 2), np.float32)
    strip = max(1, 2_000_000 // max(1, canvas.width_px * max(1, field.modes)))
    for r0 in range(0, canvas.height_px, strip):
        y = ys[r0 : r0 + strip]
        xy = np.stack(np.meshgrid(xs, y), axis=-1)
        out[r0 : r0 + len(y)] = field.at(xy)
    return out


def stated_ce90_m(cfg: GeoregistrationConfig, canvas: MapCanvas) -> float | None:
    """The horizontal accuracy (CE90, m) a producer of this map would state: that of the misregistration the
    section draws (offset, warp and rotation per axis, their variances summed: a rotation theta about the
    canvas centre moves a point r from it by theta r, with mean r^2 = (W^2 + H^2) / 12 over the canvas, half of
    it per axis). None when the section is off (an exact map declares nothing). A misregistration fault
    (sim.faults) is an error beyond what the producer states, so it does not enter."""
    if not cfg.enabled:
        return None
    theta = math.radians(cfg.rotation_std_deg)
    width_m, height_m = canvas.width_px * canvas.m_per_px, canvas.height_px * canvas.m_per_px
    var_axis = cfg.offset_std_m**2 + cfg.warp_rms_m**2 + theta**2 * (width_m**2 + height_m**2) / 24.0
    return CE90_PER_SIGMA * math.sqrt(var_axis)


def rigid_displacement(
    offset_xy_m: np.ndarray, rotation_rad: float = 0.0, center_xy_m: np.ndarray | None = None
) -> Displacement:
    """A known misregistration: the image shifted by offset_xy_m (2,) metres and rotated by rotation_rad
    (counter-clockwise) about center_xy_m (default the map origin)."""
    z = np.zeros((0, 2))
    return Displacement(
        np.asarray(offset_xy_m, dtype=np.float64).reshape(2),
        float(rotation_rad),
        np.zeros(2) if center_xy_m is None else np.asarray(center_xy_m, dtype=np.float64).reshape(2),
        z,
        z,
        z,
    )


def draw_displacement(canvas: MapCanvas, cfg: GeoregistrationConfig, rng: np.random.Generator) -> Displacement:
    """A random misregistration of a map over `canvas`: offset ~ N(0, offset_std_m^2) per axis, rotation
    ~ N(0, rotation_std_deg^2) about the canvas centre, and WARP_MODES sinusoids per axis with wavelengths
    0.6-1.6 x warp_wavelength_m in random directions, scaled so the warp's RMS per axis is warp_rms_m.
    Disabled: the zero field. The draws are the same whatever the magnitudes (only scaled)."""
    centre = np.array(
        [0.5 * (canvas.x_min_m + canvas.x_max_m), 0.5 * (canvas.y_min_m + canvas.y_max_m)], np.float64
    )
    offset = rng.normal(0.0, 1.0, 2)
    rot = rng.normal(0.0, 1.0)
    theta = rng.uniform(0.0, 2 * np.pi, WARP_MODES)
    lam = cfg.warp_wavelength_m * rng.uniform(0.6, 1.6, WARP_MODES)
    phase = rng.uniform(0.0, 2 * np.pi, (WARP_MODES, 2))
    weight = rng.uniform(0.5, 1.0, (WARP_MODES, 2))
    if not cfg.enabled:
        return rigid_displacement(np.zeros(2), 0.0, centre)
    k = (2 * np.pi / lam)[:, None] * np.stack([np.cos(theta), np.sin(theta)], axis=1)
    # a sinusoid of amplitude a has mean square a^2 / 2: scale so sum(a^2)/2 = warp_rms_m^2 per axis
    amp = weight * cfg.warp_rms_m * np.sqrt(2.0 / np.sum(weight**2, axis=0, keepdims=True))
    return Displacement(
        offset * cfg.offset_std_m, math.radians(cfg.rotation_std_deg) * rot, centre, k, phase, amp
    )


def displacement_field(canvas: MapCanvas, cfg: GeoregistrationConfig, rng: np.random.Generator) -> np.ndarray:
    """(H,W,2) float32 displacement (dx east, dy north) metres of the map over `canvas` (see draw_displacement)."""
    return draw_displacement(canvas, cfg, rng).on_canvas(canvas)


def warp_raster(raster: GeoRaster, field_m: np.ndarray, strip_px: int = 1024) -> GeoRaster:
    """The raster as a misregistered map shows it: the feature at map point p appears at q with q - d(q) = p,
    for field_m = d (H,W,2) metres on raster.canvas. Bilinear; outside the source, the edge is reflected. The
    result keeps raster.canvas and raster.geo (it claims the true georeference). Works for (H,W,C) uint8
    orthophotos and (H,W) float32 similarity maps."""
    canvas = raster.canvas
    field = np.asarray(field_m, np.float32)
    if field.shape != (*canvas.shape, 2):
        raise ValueError(f"field_m must be (H,W,2) = {(*canvas.shape, 2)} for this raster, got {field.shape}")
    src = np.ascontiguousarray(raster.pixels)
    out = np.empty_like(src)
    inv = np.float32(1.0 / canvas.m_per_px)
    cols = np.arange(canvas.width_px, dtype=np.float32)
    for r0 in range(0, canvas.height_px, strip_px):
        f = field[r0 : r0 + strip_px]
        rows = np.arange(r0, r0 + len(f), dtype=np.float32)
        # source pixel of p = q - d: x decreases by dx (cols), y by dy (rows run south: row increases)
        map_x = cols[None, :] - f[..., 0] * inv
        map_y = rows[:, None] + f[..., 1] * inv
        out[r0 : r0 + len(f)] = cv2.remap(
            src, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT
        ).reshape(out[r0 : r0 + len(f)].shape)
    return GeoRaster(out, canvas, raster.geo)
