"""The localizer-variant benchmark's stage cache (benchmarks/stage_cache.py): a replay that reads the odometry, BEV
and similarity from the cache gives exactly the poses of one that computes them, and the cache key follows what
the cached outputs depend on."""

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

import bench_variants  # noqa: E402
import stage_cache  # noqa: E402

METHODS = ["simimappose", "colormappose"]


def _poses(run: Path) -> dict[str, str]:
    return {m: (run / m / "estimate.tum").read_text() for m in METHODS}


def test_cached_replay_gives_the_computed_poses(tiny_log, tmp_path):
    plain = bench_variants.run_variant(tiny_log, "a", {}, METHODS, tmp_path / "plain", None)
    cache = tmp_path / "cache"
    recorded = bench_variants.run_variant(tiny_log, "a", {}, METHODS, tmp_path / "rec", cache)
    (folder,) = list((cache / tiny_log.name).iterdir())
    assert (folder / "done.json").exists() and len(list(folder.glob("*.npz"))) == 6
    read = bench_variants.run_variant(tiny_log, "a", {}, METHODS, tmp_path / "read", cache)
    expected = _poses(tmp_path / "plain" / f"{tiny_log.name}-a")
    for out in ("rec", "read"):
        got = _poses(tmp_path / out / f"{tiny_log.name}-a")
        assert got == expected, out
    assert plain["results"] == recorded["results"] == read["results"]


def test_the_key_follows_the_shared_stages_only(tiny_log):
    from simimap.pipeline import PipelineConfig

    base = PipelineConfig()
    key = stage_cache.cache_key(tiny_log, base)
    pf_changed = PipelineConfig.model_validate({"method": {"pf_preset": "paper", "init_scan_radius_m": 5.0}})
    assert stage_cache.cache_key(tiny_log, pf_changed) == key  # the filter reads the same cached stages
    bev_changed = PipelineConfig.model_validate({"bev": {"window_frames": 50}})
    assert stage_cache.cache_key(tiny_log, bev_changed) != key
    sim_changed = PipelineConfig.model_validate({"method": {"trajectory_window_m": 40.0}})
    assert stage_cache.cache_key(tiny_log, sim_changed) != key


def test_the_key_follows_the_unet_weights(tiny_log, tmp_path):
    from simimap.pipeline import PipelineConfig

    shipped = stage_cache.ROOT / "simimap/similarity/weights/unet.pt"
    other = tmp_path / "unet.pt"
    other.write_bytes(shipped.read_bytes())
    cfg = PipelineConfig.model_validate({"method": {"bev_similarity": {"weights_path": str(other)}}})
    key = stage_cache.cache_key(tiny_log, cfg)
    other.write_bytes(shipped.read_bytes() + b"retrained")  # the same path, other weights
    assert stage_cache.cache_key(tiny_log, cfg) != key


def test_a_variant_can_change_the_initial_error(tiny_log, tmp_path):
    """bench_variants' "initial_error" key: the kidnap moves every method's estimate by its vector from its time on
    (the odometry baseline too: it has nothing to come back to), and it is no PipelineConfig override."""
    def xy(variant: str, over: dict) -> list[tuple[float, float, float]]:
        bench_variants.run_variant(tiny_log, variant, over, ["odometry"], tmp_path, None)
        rows = (tmp_path / f"{tiny_log.name}-{variant}" / "estimate.tum").read_text().split("\n")  # one method
        return [tuple(float(v) for v in r.split()[:3]) for r in rows if r and not r.startswith("#")]

    plain = xy("plain", {})
    moved = xy("kidnap", {"initial_error": {"kidnaps": [(plain[3][0], 20.0, -5.0, 0.0)]}})
    assert len(moved) == len(plain) == 6 and moved[:3] == plain[:3]
    for (t, x, y), (_, x0, y0) in zip(moved[3:], plain[3:], strict=True):
        assert abs(x - x0 - 20.0) < 1e-6 and abs(y - y0 + 5.0) < 1e-6, t
