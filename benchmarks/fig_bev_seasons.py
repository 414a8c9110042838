"""The paper's Fig. 8 layout with real BEV images: the satellite patch of one place beside the BEV images that
BevBuilder makes there from simulated LiDAR + cameras in summer, autumn, winter and night IR, and below each its
road-similarity image (satellite: the precomputed global satellite similarity map, cropped).

    python benchmarks/fig_bev_seasons.py --out docs/img/fig8_bev_seasons.jpg [--scene smoke --frames 80]

True poses stand in for the odometry (this isolates the BEV and similarity stages from odometry drift).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from bench_similarity import _label, _to_rgb_vis, real_bev_conditions  # noqa: E402

from sim.world.orthophoto import satellite_map  # noqa: E402
from simimap.geo import GeoRaster  # noqa: E402
from simimap.matching import warp_patch  # noqa: E402
from simimap.similarity import BevSimilarityConfig, FeatureExtractor, SatSimilarityConfig  # noqa: E402
from simimap.similarity.satmap import compute_satellite_similarity  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="smoke")
    ap.add_argument("--frames", type=int, default=80, help="frames driven per condition (the figure shows the last)")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    extractor = FeatureExtractor()
    real = real_bev_conditions(args.scene, args.frames, args.frames, BevSimilarityConfig(), extractor,
                               score_from=args.frames - 1)
    world, poses = real.pop("_world"), real.pop("_pose")
    sat = satellite_map(world)
    sat_sim = GeoRaster(compute_satellite_similarity(sat, world.route_xy_map_m, SatSimilarityConfig(), extractor),
                        sat.canvas, sat.geo)
    first = next(iter(real.values()))["images"]
    shape, pose = first[0].shape[:2], next(iter(poses.values())).as_array()
    top = [_label(np.clip(warp_patch(sat, pose, shape, 0.2), 0, 255).astype(np.uint8), "satellite")]
    bottom = [_to_rgb_vis(warp_patch(sat_sim, pose, shape, 0.2)[..., 0])]
    for name, d in real.items():
        img, sim_img, _ = d["images"]
        top.append(_label(img, f"BEV {name} (AUC {d['similarity_auc']:.2f})"))
        bottom.append(_to_rgb_vis(sim_img))
    fig = np.vstack([np.hstack(top), np.hstack(bottom)])
    scale = min(1.0, 1500 / fig.shape[1])
    fig = cv2.resize(fig, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.out), cv2.cvtColor(fig, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 85])
    print(f"wrote {args.out}: poses {[(round(p.x_m, 1), round(p.y_m, 1)) for p in poses.values()]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
