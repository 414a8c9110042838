"""Road-similarity space (paper §III-C): U-Net features, trajectory prototypes, BEV and satellite similarity.

Importing this package does not import torch: the configs and the prototype math are torch-free, and the
torch-using entry points are loaded on first access (PEP 562 module __getattr__):

- `BevSimilarity(cfg).update(bev, trajectory_odom_xy) -> (H,W) float32`  (bev_similarity.py)
- `satellite_similarity(sat, route_xy_map_m, cfg, cache_dir) -> GeoRaster (H,W) float32`  (satmap.py)
- `FeatureExtractor(weights_path).features(image, mask) -> (64,H,W) float32`  (features.py)
- `train_similarity(images, cfg, seed)`, `train_and_save(images, cfg, out_dir, seed)`  (train.py)
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from simimap.similarity.config import BevSimilarityConfig, SatSimilarityConfig, UNetConfig
from simimap.similarity.prototypes import OnlinePrototypes, PrototypeConfig, road_similarity

if TYPE_CHECKING:
    from simimap.similarity.bev_similarity import BevSimilarity
    from simimap.similarity.features import FeatureExtractor
    from simimap.similarity.satmap import satellite_similarity
    from simimap.similarity.train import TrainConfig, train_and_save, train_similarity

_LAZY = {
    "BevSimilarity": "simimap.similarity.bev_similarity",
    "FeatureExtractor": "simimap.similarity.features",
    "satellite_similarity": "simimap.similarity.satmap",
    "TrainConfig": "simimap.similarity.train",
    "train_similarity": "simimap.similarity.train",
    "train_and_save": "simimap.similarity.train",
}

__all__ = [
    "BevSimilarity",
    "BevSimilarityConfig",
    "FeatureExtractor",
    "OnlinePrototypes",
    "PrototypeConfig",
    "SatSimilarityConfig",
    "TrainConfig",
    "UNetConfig",
    "road_similarity",
    "satellite_similarity",
    "train_and_save",
    "train_similarity",
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'simimap.similarity' has no attribute {name!r}")
