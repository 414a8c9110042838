"""Self-supervised training of the road-similarity U-Net on image reconstruction (paper §III-C, §V).

Task: masked denoising reconstruction. Each training crop is normalized like at inference
(`features.normalize_image`), then corrupted: square blocks are blanked (set to the mean, 0) and Gaussian
noise is added; the network must reconstruct the clean crop. Blanking forces the features to carry context
(what the surface around a pixel looks like), not just the pixel's own colour, so the 64-channel feature
layer is not a trivial identity. Random flips and 90-degree rotations augment the crops (BEV and satellite
images have no preferred orientation in the map).

Deterministic for a seed: numpy Generator for crop order/positions/corruption, torch.manual_seed for the
initial weights, deterministic algorithms and a fixed thread count for the duration of training.
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from pydantic import Field

from simimap.config import Config
from simimap.similarity.config import UNetConfig
from simimap.similarity.features import file_sha256, normalize_image
from simimap.similarity.model import UNet

log = logging.getLogger(__name__)


class TrainConfig(Config):
    model: UNetConfig = UNetConfig()
    steps: int = Field(2000, ge=1)
    batch_size: int = Field(8, ge=1)
    crop_px: int = Field(128, ge=16)  # must be a multiple of model.downsample_factor
    lr: float = Field(2e-3, gt=0.0)
    lr_final_fraction: float = Field(0.05, gt=0.0, le=1.0)  # cosine decay to lr * this
    mask_block_px: int = Field(8, ge=1)
    mask_fraction: float = Field(0.3, ge=0.0, lt=1.0)  # share of blocks blanked in the input
    noise_std: float = Field(0.1, ge=0.0)  # in normalized units
    threads: int = Field(1, ge=1, le=64)
    max_minutes: float = Field(28.0, gt=0.0)  # stop (with a warning) when exceeded
    val_crops: int = Field(24, ge=1)
    log_every: int = Field(100, ge=1)


@dataclass
class TrainResult:
    state_dict: dict[str, torch.Tensor]
    metrics: dict[str, float | int] = field(default_factory=dict)
    loss_curve: list[tuple[int, float]] = field(
        default_factory=list
    )  # (step, mean train loss since last log)


@contextlib.contextmanager
def _torch_determinism(threads: int) -> Iterator[None]:
    old_threads = torch.get_num_threads()
    old_det = torch.are_deterministic_algorithms_enabled()
    torch.set_num_threads(threads)
    torch.use_deterministic_algorithms(True)
    try:
        yield
    finally:
        torch.set_num_threads(old_threads)
        torch.use_deterministic_algorithms(old_det)


def _as_pairs(
    images: Sequence[np.ndarray | tuple[np.ndarray, np.ndarray]], crop: int
) -> list[tuple[np.ndarray, np.ndarray | None]]:
    out = []
    for i, item in enumerate(images):
        img, mask = item if isinstance(item, tuple) else (item, None)
        img = np.asarray(img)
        if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
            raise ValueError(f"training image {i}: expected (H,W,3) uint8, got {img.shape} {img.dtype}")
        if img.shape[0] < crop or img.shape[1] < crop:
            raise ValueError(f"training image {i} is {img.shape[:2]}, smaller than crop_px={crop}")
        out.append((img, mask))
    if not out:
        raise ValueError("no training images given")
    return out


def _sample_batch(pairs, n: int, cfg: TrainConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """-> clean (n,3,c,c) float32 normalized crops and valid masks (n,1,c,c) float32."""
    c = cfg.crop_px
    clean = np.empty((n, 3, c, c), np.float32)
    valid = np.ones((n, 1, c, c), np.float32)
    for b in range(n):
        img, mask = pairs[int(rng.integers(len(pairs)))]
        r = int(rng.integers(img.shape[0] - c + 1))
        q = int(rng.integers(img.shape[1] - c + 1))
        crop = img[r : r + c, q : q + c]
        m = None if mask is None else mask[r : r + c, q : q + c]
        x = normalize_image(crop, m)
        k = int(rng.integers(4))
        flip = bool(rng.integers(2))
        x = np.rot90(x, k, axes=(1, 2))
        if flip:
            x = x[:, :, ::-1]
        clean[b] = x
        if m is not None:
            mm = np.rot90(m, k)
            valid[b, 0] = mm[:, ::-1] if flip else mm
    return clean, valid


def _corrupt(clean: np.ndarray, valid: np.ndarray, cfg: TrainConfig, rng: np.random.Generator) -> np.ndarray:
    n, _, c, _ = clean.shape
    nb = int(np.ceil(c / cfg.mask_block_px))
    keep = rng.random((n, 1, nb, nb)) >= cfg.mask_fraction
    keep = np.repeat(np.repeat(keep, cfg.mask_block_px, axis=2), cfg.mask_block_px, axis=3)[:, :, :c, :c]
    noisy = clean + cfg.noise_std * rng.standard_normal(clean.shape).astype(np.float32)
    return (noisy * keep * valid).astype(np.float32)


def _loss(model: UNet, x_in: np.ndarray, clean: np.ndarray, valid: np.ndarray) -> torch.Tensor:
    recon, _ = model(torch.from_numpy(x_in))
    v = torch.from_numpy(valid)
    err = (recon - torch.from_numpy(clean)) ** 2 * v
    return err.sum() / (3.0 * v.sum().clamp_min(1.0))


def train_similarity(
    images: Sequence[np.ndarray | tuple[np.ndarray, np.ndarray]], cfg: TrainConfig, seed: int
) -> TrainResult:
    """Train the U-Net by masked denoising reconstruction.

    images: (H,W,3) uint8 images, or (image, valid mask (H,W) bool) pairs, each at least crop_px square.
    Returns the trained state_dict and metrics (val_loss_initial/final on a fixed held-out set of crops,
    steps done, wall_s). Same images + cfg + seed give the same weights.
    """
    if cfg.crop_px % cfg.model.downsample_factor:
        raise ValueError(f"crop_px={cfg.crop_px} must be a multiple of {cfg.model.downsample_factor}")
    pairs = _as_pairs(images, cfg.crop_px)
    rng = np.random.default_rng(seed)
    val_rng = np.random.default_rng([seed, 1])
    val_clean, val_valid = _sample_batch(pairs, cfg.val_crops, cfg, val_rng)
    val_in = _corrupt(val_clean, val_valid, cfg, val_rng)
    t0 = time.perf_counter()
    curve: list[tuple[int, float]] = []
    with _torch_determinism(cfg.threads):
        torch.manual_seed(seed)
        model = UNet(cfg.model)
        opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(
            opt, T_max=cfg.steps, eta_min=cfg.lr * cfg.lr_final_fraction
        )

        def val_loss() -> float:
            model.eval()
            with torch.no_grad():
                v = float(_loss(model, val_in, val_clean, val_valid))
            model.train()
            return v

        v0 = val_loss()
        running, n_run, step = 0.0, 0, 0
        for step in range(1, cfg.steps + 1):
            clean, valid = _sample_batch(pairs, cfg.batch_size, cfg, rng)
            x_in = _corrupt(clean, valid, cfg, rng)
            loss = _loss(model, x_in, clean, valid)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            running += float(loss.detach())
            n_run += 1
            if step % cfg.log_every == 0 or step == cfg.steps:
                curve.append((step, running / n_run))
                log.info(
                    "step %d/%d loss %.4f (%.0f s)",
                    step,
                    cfg.steps,
                    running / n_run,
                    time.perf_counter() - t0,
                )
                running, n_run = 0.0, 0
            if time.perf_counter() - t0 > 60.0 * cfg.max_minutes:
                log.warning("training stopped at step %d: max_minutes=%.1f exceeded", step, cfg.max_minutes)
                break
        v1 = val_loss()
    metrics = {
        "val_loss_initial": v0,
        "val_loss_final": v1,
        "steps": step,
        "images": len(pairs),
        "wall_s": time.perf_counter() - t0,
    }
    state = {k: v.detach().clone() for k, v in model.state_dict().items()}
    return TrainResult(state, metrics, curve)


def save_weights(
    result: TrainResult,
    cfg: TrainConfig,
    out_dir: Path | str,
    seed: int,
    dataset: dict | None = None,
    name: str = "unet",
) -> Path:
    """Write `<name>.pt` (state_dict) and `<name>.toml` ([model] = UNetConfig, [train], seed, metrics,
    dataset description, weights sha256). Returns the .pt path."""
    import tomli_w

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    pt = out / f"{name}.pt"
    tmp = pt.with_suffix(".pt.tmp")
    torch.save(result.state_dict, tmp)
    tmp.replace(pt)
    train_tbl = cfg.model_dump(mode="json")
    model_tbl = train_tbl.pop("model")
    meta = {
        "model": model_tbl,
        "train": train_tbl,
        "seed": seed,
        "weights_sha256": file_sha256(pt),
        "metrics": {k: (float(v) if isinstance(v, float) else int(v)) for k, v in result.metrics.items()},
        "dataset": dataset or {},
    }
    (out / f"{name}.toml").write_text(tomli_w.dumps(meta), encoding="utf-8")
    return pt


def train_and_save(
    images: Sequence[np.ndarray | tuple[np.ndarray, np.ndarray]],
    cfg: TrainConfig,
    out_dir: Path | str,
    seed: int,
    dataset: dict | None = None,
) -> tuple[Path, TrainResult]:
    """Train (train_similarity) and write the weights + config TOML into out_dir (save_weights)."""
    result = train_similarity(images, cfg, seed)
    return save_weights(result, cfg, out_dir, seed, dataset), result


def load_train_config(path: Path | str) -> TrainConfig:
    """TrainConfig from a TOML file: either a bare TrainConfig table or a shipped weights TOML
    ([model] + [train] tables)."""
    import tomllib

    data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    if "train" in data:
        return TrainConfig.model_validate({**data["train"], "model": data.get("model", {})})
    return TrainConfig.model_validate(data)
