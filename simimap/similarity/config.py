"""Configuration of the road-similarity stage (torch-free, so that configs load without importing torch)."""

from __future__ import annotations

from pydantic import Field

from simimap.config import Config
from simimap.similarity.prototypes import FeatureNorm, PrototypeConfig


class UNetConfig(Config):
    """Architecture of the U-Net. Changing any field changes the weights file's expected tensors."""

    channels: tuple[int, ...] = (8, 16, 32, 64)  # encoder widths, full res first; len = number of levels
    feature_channels: int = Field(64, ge=1)  # width of the feature layer (paper: 64)
    in_channels: int = 3

    @property
    def downsample_factor(self) -> int:
        """Input height/width must be a multiple of this (features.py pads to it)."""
        return 2 ** (len(self.channels) - 1)


class BevSimilarityConfig(Config):
    """BEV road similarity (paper §III-C). Features are recomputed every `feature_every_n_frames` BEV frames
    (at `feature_scale` of the BEV resolution); in between, the last similarity image is warped to the current
    BEV pose and masked with the current observed mask."""

    weights_path: str | None = None  # None: the shipped weights
    feature_scale: float = Field(0.5, gt=0.05, le=1.0)  # run the U-Net on the BEV resized by this factor
    # network on every n-th frame, the last similarity warped in between (benchmarks/bench_similarity.py:
    # n=2 costs no AUC on a 5 m/s drive at 10 Hz and halves the cost)
    feature_every_n_frames: int = Field(2, ge=1, le=100)
    feature_norm: FeatureNorm = "standardize"  # per-image normalization (prototypes.normalize_features)
    footprint_half_width_m: float = Field(1.0, ge=0.0, le=5.0)  # lateral extent of the driven pixels
    # skip the newest metres of trajectory (that ground may not be observed yet)
    min_trajectory_age_m: float = Field(0.0, ge=0.0)
    # fill unobserved pixels this close to observed ones before the network (sparse far field of a LiDAR BEV);
    # the output is still 0 wherever bev.observed is False
    fill_holes_px: int = Field(2, ge=0, le=20)
    prototypes: PrototypeConfig = PrototypeConfig()


class SatSimilarityConfig(Config):
    """Global satellite road-similarity map (paper §III-C, Fig. 7): patches centred on route points every
    `spacing_m`, prototypes from the route's pixels in each patch, feathered stitching into one map."""

    weights_path: str | None = None
    patch_px: int = Field(512, ge=32, le=4096)
    spacing_m: float = Field(40.0, gt=0.0)
    # pixels within this distance of the route are its road samples
    route_half_width_m: float = Field(1.0, ge=0.0, le=10.0)
    feature_scale: float = Field(1.0, gt=0.05, le=1.0)
    feature_norm: FeatureNorm = "standardize"
    prototypes: PrototypeConfig = PrototypeConfig(vectors_per_update=256)
