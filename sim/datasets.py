"""Training images for the road-similarity U-Net, made from the testbed's own imagery (issue 6).

For each world seed: square patches centred near trails (random points along every trail, jittered by up to
`jitter_m`) and at random points of the world, each rendered as

- the satellite orthophoto (capture season, canopy, shadows: `render_orthophoto`), and
- the drive-time ground as the vehicle's BEV sees it (`render_ground`), per season in RGB by day and in
  thermal IR by night.

The world seeds used for training should differ from the ones used to score the similarity (benchmarks use
the scene's own seed): `training_seeds` gives a disjoint default range.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from sim.scenario import Scenario, Season, TimeOfDay, load_scenario
from sim.world.appearance import render_ground
from sim.world.generate import generate_world
from sim.world.model import World
from sim.world.orthophoto import render_orthophoto
from simimap.geo import MapCanvas
from simimap.types import Modality

if TYPE_CHECKING:
    from simimap.similarity.train import TrainConfig

log = logging.getLogger(__name__)

# (season, time of day, modality) of the BEV-like renders: RGB by day, thermal IR by night (paper §III-B)
GROUND_CONDITIONS: tuple[tuple[Season, TimeOfDay, Modality], ...] = tuple(
    [(s, TimeOfDay.DAY, Modality.RGB) for s in Season] + [(s, TimeOfDay.NIGHT, Modality.IR) for s in Season]
)


def training_seeds(n: int, start: int = 1000) -> list[int]:
    """n world seeds from `start` on, away from the packaged scenes' seeds (< 1000)."""
    return list(range(start, start + n))


@dataclass(frozen=True)
class DatasetSpec:
    """What `similarity_training_images` renders (recorded beside the trained weights)."""

    seeds: tuple[int, ...]
    patches_per_world: int = 12
    patch_px: int = 192
    m_per_px: float = 0.2
    jitter_m: float = 25.0
    off_trail_fraction: float = 0.25  # share of patches at uniform random points of the world
    route_length_m: float = 500.0  # shorter routes than the default scene: more worlds for the same time

    def describe(self, base: Scenario | None = None, rng_seed: int | None = None) -> dict:
        """A TOML-able record of the dataset (with the base scene's name and the crop RNG's seed if given)."""
        extra = {} if base is None else {"base_scene": base.name}
        if rng_seed is not None:
            extra["rng_seed"] = int(rng_seed)
        return {
            **extra,
            "source": "sim.datasets.similarity_training_images (render_orthophoto + render_ground)",
            "seeds": list(self.seeds),
            "patches_per_world": self.patches_per_world,
            "patch_px": self.patch_px,
            "m_per_px": self.m_per_px,
            "jitter_m": self.jitter_m,
            "off_trail_fraction": self.off_trail_fraction,
            "route_length_m": self.route_length_m,
            "conditions": ["satellite"] + [f"{s.value}-{t.value}-{m.value}" for s, t, m in GROUND_CONDITIONS],
        }


def patch_centres(
    world: World,
    n: int,
    jitter_m: float,
    off_trail_fraction: float,
    margin_m: float,
    rng: np.random.Generator,
) -> np.ndarray:
    """(n,2) map-frame centres: most near trail points (jittered), the rest uniform over the world canvas
    shrunk by margin_m."""
    pts = np.vstack([t.xy_map_m for t in world.trails])
    n_off = int(round(n * off_trail_fraction))
    near = pts[rng.integers(len(pts), size=n - n_off)] + rng.uniform(-jitter_m, jitter_m, size=(n - n_off, 2))
    c = world.canvas
    lo = np.array([c.x_min_m + margin_m, c.y_min_m + margin_m])
    hi = np.array([c.x_max_m - margin_m, c.y_max_m - margin_m])
    off = rng.uniform(lo, np.maximum(hi, lo + 1e-3), size=(n_off, 2))
    return np.vstack([near, off])


def iter_training_images(
    base: Scenario, spec: DatasetSpec, rng: np.random.Generator
) -> Iterator[tuple[str, np.ndarray]]:
    """Yields (condition name, (patch_px, patch_px, 3) uint8 image), world by world."""
    half = spec.patch_px * spec.m_per_px / 2
    for seed in spec.seeds:
        scenario = base.with_overrides(**{"seed": int(seed), "trails.route_length_m": spec.route_length_m})
        world = generate_world(scenario)
        centres = patch_centres(
            world, spec.patches_per_world, spec.jitter_m, spec.off_trail_fraction, half, rng
        )
        for xy in centres:
            canvas = MapCanvas.around(xy, spec.patch_px, spec.m_per_px)
            yield "satellite", render_orthophoto(world, canvas)
            for season, tod, modality in GROUND_CONDITIONS:
                yield (
                    f"{season.value}-{tod.value}-{modality.value}",
                    render_ground(world, canvas, season, tod, modality),
                )
        log.info("training images: world seed %d done", seed)


def similarity_training_images(
    base: Scenario, spec: DatasetSpec, rng: np.random.Generator
) -> list[np.ndarray]:
    """All images of `iter_training_images` as a list ((patch_px, patch_px, 3) uint8 each)."""
    return [img for _, img in iter_training_images(base, spec, rng)]


def default_spec(n_worlds: int = 8, seeds: Sequence[int] | None = None) -> DatasetSpec:
    return DatasetSpec(seeds=tuple(seeds) if seeds is not None else tuple(training_seeds(n_worlds)))


def train_similarity_from_sim(
    out_dir: Path | str,
    seed: int = 0,
    minutes: float | None = None,
    n_worlds: int = 8,
    base_scene: str = "default",
    cfg: TrainConfig | None = None,
) -> tuple[Path, dict]:
    """Render the training images (`n_worlds` worlds of `base_scene` with training_seeds) and train the
    U-Net (simimap.similarity.train.train_and_save) into out_dir. `minutes` caps the training time
    (TrainConfig.max_minutes). Returns (weights .pt path, metrics). The shipped weights were made by this
    function with the defaults (seed 0): see simimap/similarity/weights/unet.toml."""
    from simimap.similarity.train import TrainConfig, train_and_save

    cfg = cfg or TrainConfig()
    if minutes is not None:
        cfg = cfg.model_copy(update={"max_minutes": float(minutes)})
    base = load_scenario(base_scene)
    spec = default_spec(n_worlds)
    images = similarity_training_images(base, spec, np.random.default_rng(seed))
    log.info("similarity training: %d images from %d worlds", len(images), n_worlds)
    pt, result = train_and_save(images, cfg, out_dir, seed, dataset=spec.describe(base, rng_seed=seed))
    return pt, result.metrics
