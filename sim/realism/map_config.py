"""The prior map's and the route's field-grade effects (issue 13): the four `[realism]` map sections.

    satellite        sim.realism.satellite        another sensor and day: texture, resolution, relief, sun, JPEG
    georegistration  sim.realism.georegistration  the map misplaced by a global offset and a smooth warp
    route            sim.realism.route            the route digitised from the map; the driver wanders
    world_change     sim.realism.world_change     trails overgrown, new tracks, narrower trails, puddles

Each section's `enabled` (and the route's `wander_enabled`) left out takes the scenario's `[realism] profile`
("field": on, "ideal": off); set, it overrides the profile, as every other realism key does. The magnitudes have
their sourced defaults (scenes/README.md) and apply whenever the effect is on. `MapRealismConfig` bundles the four
resolved sections (`RealismConfig.map_realism` gives the scenario's); `.ideal()` switches everything off (today's
exact map and route), `.field()` turns every effect on. Each effect draws from its own stream of the scenario seed
(`effect_rng`), so turning one on or off never changes another's draws.

This module holds configuration only (no sim.world import), so that the scenario schema can hold it.
"""

from __future__ import annotations

import zlib

import numpy as np
from pydantic import Field, model_validator

from simimap.config import Config

OnOff = bool | None  # None: the profile's value (field: on, ideal: off)


class SatelliteRealismConfig(Config):
    """[realism.satellite]: how the capture differs from the drive-time view. Each effect can be turned off
    alone: own_fine_texture = false, pan_gsd_m = 0 (no resampling), jpeg_quality = 0 (lossless),
    off_nadir_max_deg = 0 (nadir), sun ranges of one value."""

    enabled: OnOff = None
    own_fine_texture: bool = True
    pan_gsd_m: float = Field(0.4, ge=0.0, le=5.0)  # native luminance sample distance (0: none)
    ms_gsd_m: float = Field(1.6, ge=0.0, le=20.0)  # native colour sample distance (0: as the luminance)
    jpeg_quality: int = Field(75, ge=0, le=100)  # 0: no compression
    off_nadir_min_deg: float = Field(5.0, ge=0.0, le=45.0)
    off_nadir_max_deg: float = Field(25.0, ge=0.0, le=45.0)
    sun_azimuth_min_deg: float = Field(120.0, ge=0.0, le=360.0)  # clockwise from north
    sun_azimuth_max_deg: float = Field(240.0, ge=0.0, le=360.0)
    sun_elevation_min_deg: float = Field(30.0, gt=5.0, le=90.0)
    sun_elevation_max_deg: float = Field(65.0, gt=5.0, le=90.0)

    @model_validator(mode="after")
    def _ordered(self) -> SatelliteRealismConfig:
        self.require_ordered(("off_nadir_min_deg", "off_nadir_max_deg"), ("sun_azimuth_min_deg", "sun_azimuth_max_deg"),
                             ("sun_elevation_min_deg", "sun_elevation_max_deg"))
        if 0.0 < self.ms_gsd_m < self.pan_gsd_m:
            raise ValueError(
                f"ms_gsd_m ({self.ms_gsd_m}) must be at least pan_gsd_m ({self.pan_gsd_m}): colour is never finer"
            )
        return self


class GeoregistrationConfig(Config):
    """[realism.georegistration]: how far the satellite image lies from its claimed georeference."""

    enabled: OnOff = None
    # global offset, std per axis (m): 1.0 m per axis = 1.4 m RMS radial, 2.1 m CE90 (WorldView-3 without GCPs:
    # 3.5 m CE90, i.e. 1.6 m per axis; a modest default, raise it for Google-Earth-grade maps)
    offset_std_m: float = Field(1.0, ge=0.0, le=50.0)
    # smooth warp over the map, RMS per axis (m), and its dominant wavelength (m)
    warp_rms_m: float = Field(0.5, ge=0.0, le=50.0)
    warp_wavelength_m: float = Field(300.0, ge=20.0, le=20000.0)
    rotation_std_deg: float = Field(0.0, ge=0.0, le=10.0)  # a global rotation about the canvas centre


class RouteRealismConfig(Config):
    """[realism.route]: the digitised planned route (enabled) and the wandering driver (wander_enabled)."""

    enabled: OnOff = None
    vertex_spacing_min_m: float = Field(5.0, gt=0.5, le=200.0)
    vertex_spacing_max_m: float = Field(20.0, gt=0.5, le=200.0)
    lateral_error_std_m: float = Field(0.8, ge=0.0, le=20.0)  # clicking error, clipped at 3 std
    lateral_error_correlation_m: float = Field(30.0, gt=0.0, le=2000.0)  # along the route (Gaussian kernel std)
    wander_enabled: OnOff = None
    wander_std_m: float = Field(0.25, ge=0.0, le=5.0)  # the driver's lateral offset from the centreline
    wander_correlation_m: float = Field(25.0, gt=0.0, le=2000.0)
    wander_max_m: float = Field(0.5, ge=0.0, le=5.0)  # half the trail's width left beside the vehicle

    @model_validator(mode="after")
    def _ordered(self) -> RouteRealismConfig:
        self.require_ordered(("vertex_spacing_min_m", "vertex_spacing_max_m"))
        return self

    @property
    def max_lateral_error_m(self) -> float:
        """The largest offset of a digitised vertex from the (misregistered) centreline: 3 std."""
        return 3.0 * self.lateral_error_std_m


class WorldChangeConfig(Config):
    """[realism.world_change]: how the drive-time world differs from the captured one."""

    enabled: OnOff = None
    overgrown_side_trails: int = Field(1, ge=0, le=500)  # side trails on the map, grass at drive time
    new_tracks: int = Field(1, ge=0, le=500)  # tracks at drive time that the map lacks
    new_track_width_m: float = Field(2.2, gt=1.0, le=12.0)
    edge_growth_m: float = Field(0.25, ge=0.0, le=2.0)  # vegetation over each trail edge since capture
    puddles_per_km: float = Field(4.0, ge=0.0, le=500.0)  # on the route, per km of route
    puddle_radius_min_m: float = Field(0.3, gt=0.0, le=5.0)
    puddle_radius_max_m: float = Field(0.9, gt=0.0, le=5.0)

    @model_validator(mode="after")
    def _ordered(self) -> WorldChangeConfig:
        self.require_ordered(("puddle_radius_min_m", "puddle_radius_max_m"))
        return self


SWITCHES = (("satellite", "enabled"), ("georegistration", "enabled"), ("route", "enabled"),
            ("route", "wander_enabled"), ("world_change", "enabled"))


class MapRealismConfig(Config):
    """The four map sections with every switch resolved (True/False); see the module doc."""

    satellite: SatelliteRealismConfig = SatelliteRealismConfig()
    georegistration: GeoregistrationConfig = GeoregistrationConfig()
    route: RouteRealismConfig = RouteRealismConfig()
    world_change: WorldChangeConfig = WorldChangeConfig()

    def resolved(self, field: bool) -> MapRealismConfig:
        """A copy whose switches left at None take `field` (the profile: True under "field", False under "ideal")."""
        update = {}
        for section, key in SWITCHES:
            cfg = update.get(section, getattr(self, section))
            if getattr(cfg, key) is None:
                cfg = cfg.model_copy(update={key: field})
            update[section] = cfg
        return self.model_copy(update=update)

    @classmethod
    def ideal(cls) -> MapRealismConfig:
        """Everything off: the satellite image and route of the ideal profile (exact tests)."""
        return cls().resolved(False)

    @classmethod
    def field(cls) -> MapRealismConfig:
        """Every effect on at its sourced default magnitude."""
        return cls().resolved(True)

    @property
    def any_enabled(self) -> bool:
        return any(bool(getattr(getattr(self, s), k)) for s, k in SWITCHES)


def effect_rng(seed: int, effect: str) -> np.random.Generator:
    """The random stream of one effect ("satellite", "georegistration", "route", "wander", "world_change") of
    the scenario seed: independent of the world generator's stream and of every other effect's."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), zlib.crc32(effect.encode())]))
