"""Image formation after the render, for the RGB cameras: vignetting, drifting auto-exposure and white balance,
and sensor noise (shot + read). The IR cameras are left as rendered (a microbolometer's noise and
non-uniformity are other physics: later work).

Per image, with x the rendered value / 255 (treated as linear in the light, the render's gamma ignored):

    y = clip(x * V(r) * g * w_c + n) ,   n ~ N(0, (y_e + read_e^2)) / full_well_e    (in electrons: e = y * fw)

- V(r) = 1 - corner_falloff * (r / r_corner)^2, r the distance from the principal point (the low-order radial
  vignetting model of Goldman, "Vignette and exposure calibration and compensation", IEEE TPAMI 32(12) 2010).
- g = exp(a), a an AR(1) process over frames (std `exposure_drift_std_pct` / 100, correlation time
  DRIFT_TIME_CONSTANT_S): the auto-exposure's gain as it hunts; w_c = exp(b_c) for red and blue the same with
  `white_balance_drift_std_pct` (green is the reference), each camera with its own state.
- shot noise (Poisson, as a Gaussian of variance = mean electrons) at `full_well_electrons` per full-scale
  pixel, plus read noise `read_noise_electrons`; rounded to uint8.

The noise belongs to the photosites, and a single-sensor colour camera has one colour per photosite: an RGGB
Bayer colour filter array (Bayer, US patent 3,971,065, 1976), from which the camera interpolates the two missing
colours of every pixel (demosaicing). So with noise on, the image is formed as the sensor does: each photosite
keeps its filter's colour of the render, gains and noise are applied there (one Gaussian draw per pixel, not per
channel), the raw image is quantized to 16 bits and demosaiced bilinearly (OpenCV's COLOR_BayerRGGB2RGB; the
photosites' own colours pass through unchanged), then scaled to uint8. The demosaiced noise is spatially
correlated and weaker on the interpolated colours (averages of 2 or 4 photosites), and colour edges fringe, as in
a real camera's images. Without noise (vignetting and drift alone) the channels are scaled as rendered.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from sim.realism.config import CameraEffects
from simimap.types import CameraImage, CameraModel, Modality

DRIFT_TIME_CONSTANT_S = 2.0  # correlation time of the exposure / white-balance drift (no source: see README)
RAW_FULL_SCALE = 65535  # the raw image's 16-bit full scale: 257 * 255, so a photosite's own value maps to uint8 exactly
# the RGGB mosaic: (row offset, column offset, channel) of the four photosites of a 2x2 cell
RGGB_SITES = ((0, 0, 0), (0, 1, 1), (1, 0, 1), (1, 1, 2))


def bayer_mosaic(px: np.ndarray) -> np.ndarray:
    """(H,W) float32: the rendered (H,W,3) image as the RGGB sensor's photosites see it (each its filter's channel)."""
    raw = np.empty(px.shape[:2], np.float32)
    for r, c, ch in RGGB_SITES:
        raw[r::2, c::2] = px[r::2, c::2, ch]
    return raw


class CameraFormation:
    """cfg: resolved camera effects; models: the rig's cameras (only the RGB ones are processed)."""

    def __init__(self, cfg: CameraEffects, models: tuple[CameraModel, ...]) -> None:
        self.full_well_e = cfg.value("full_well_electrons")
        self.read_e = cfg.value("read_noise_electrons")
        # read noise alone still needs the signal's scale in electrons
        self._scale_e = self.full_well_e if self.full_well_e > 0 else CameraEffects.FIELD["full_well_electrons"]
        self.exposure_std = cfg.value("exposure_drift_std_pct") / 100.0
        self.wb_std = cfg.value("white_balance_drift_std_pct") / 100.0
        self.falloff = cfg.value("vignetting_corner_falloff_pct") / 100.0
        self.models = {m.name: m for m in models if m.modality is Modality.RGB}
        self.active = bool(self.models) and any(
            v > 0 for v in (self.full_well_e, self.read_e, self.exposure_std, self.wb_std, self.falloff))
        self._vignette: dict[str, np.ndarray] = {}
        self._state: dict[str, np.ndarray] = {}
        self._last_t: dict[str, float] = {}
        self._rng: np.random.Generator | None = None

    def vignette(self, name: str) -> np.ndarray:
        """(H,W) float32 gain V(r) of a camera (1 at the principal point)."""
        v = self._vignette.get(name)
        if v is None:
            m = self.models[name]
            cx, cy = m.K[0, 2], m.K[1, 2]
            u, w = np.meshgrid(np.arange(m.width_px) - cx, np.arange(m.height_px) - cy)
            r2_corner = max(cx, m.width_px - 1 - cx) ** 2 + max(cy, m.height_px - 1 - cy) ** 2
            v = self._vignette[name] = (1.0 - self.falloff * (u * u + w * w) / r2_corner).astype(np.float32)
        return v

    def reset(self, rng: np.random.Generator) -> None:
        """Restart the drift processes (each camera's from its stationary distribution) and the noise stream."""
        self._rng = rng
        self._state = {n: rng.standard_normal(3) for n in sorted(self.models)}
        self._last_t = {}

    def gains(self, name: str) -> np.ndarray:
        """(3,) the camera's current colour gains g * w_c (R, G, B)."""
        z = self._state[name]
        return np.exp(np.array([self.exposure_std * z[0] + self.wb_std * z[1], self.exposure_std * z[0],
                                self.exposure_std * z[0] + self.wb_std * z[2]]))

    def process(self, images: tuple[CameraImage, ...] | list[CameraImage]) -> tuple[CameraImage, ...]:
        """The images as the cameras deliver them (RGB processed, IR unchanged), in the same order."""
        if not self.active:
            return tuple(images)
        if self._rng is None:
            raise RuntimeError("CameraFormation.reset(rng) must be called before processing images")
        rng = self._rng
        out = []
        for im in images:
            if im.camera not in self.models:
                out.append(im)
                continue
            last = self._last_t.get(im.camera)
            if last is not None:  # AR(1) step over the time since this camera's last image
                a = float(np.exp(-(im.t_s - last) / DRIFT_TIME_CONSTANT_S))
                self._state[im.camera] = a * self._state[im.camera] + np.sqrt(1.0 - a * a) * rng.standard_normal(3)
            self._last_t[im.camera] = im.t_s
            gains = self.gains(im.camera).astype(np.float32)
            if self.full_well_e > 0 or self.read_e > 0:
                px = self._sensor(im.pixels, self.vignette(im.camera), gains, rng)
            else:
                x = im.pixels.astype(np.float32) * np.float32(1.0 / 255.0)
                x *= self.vignette(im.camera)[..., None]
                x *= gains
                px = np.clip(np.rint(x * 255.0), 0, 255).astype(np.uint8)
            out.append(dataclasses.replace(im, pixels=px))
        return tuple(out)

    def _sensor(self, px: np.ndarray, vignette: np.ndarray, gains: np.ndarray, rng: np.random.Generator
                ) -> np.ndarray:
        """(H,W,3) uint8: the render (H,W,3) uint8 through the Bayer sensor (module docstring), in electrons."""
        e = bayer_mosaic(px)
        e *= vignette * np.float32(self._scale_e / 255.0)
        for r, c, ch in RGGB_SITES:
            e[r::2, c::2] *= gains[ch]
        np.maximum(e, 0.0, out=e)
        var = e + np.float32(self.read_e ** 2) if self.full_well_e > 0 else np.float32(self.read_e ** 2)
        e += np.sqrt(var) * rng.standard_normal(e.shape, dtype=np.float32)
        raw = np.clip(np.rint(e * np.float32(RAW_FULL_SCALE / self._scale_e)), 0, RAW_FULL_SCALE).astype(np.uint16)
        return cv2.convertScaleAbs(cv2.cvtColor(raw, cv2.COLOR_BayerRGGB2RGB), alpha=255.0 / RAW_FULL_SCALE)
