"""Road-similarity quality and cost against the simulator's truth (issue 6, paper Fig. 8 / Table II).

For a scene (default: the packaged default scene, a world the shipped weights never saw in training):

- satellite: the global satellite road-similarity map along the planned route (satellite_similarity), scored
  by ROC-AUC against the true trail mask over the route corridor (pixels within `--corridor-m` of the route);
- BEV: at `--locations` points along the route, a 500x500, 0.2 m/px BEV-like image of the drive-time ground
  (render_ground: summer, autumn, winter by day in RGB, and night IR), with the past 100 m of route as the
  driven trajectory; BevSimilarity on it, scored against the true trail mask of the same canvas.

Baselines in RGB colour space (what ColorMapPose matches in): the negative Euclidean RGB distance to
(a) the satellite's road colour (the mean satellite colour on the route near the location: what matching raw
BEV colours against the satellite map relies on) and (b) the image's own road colour (mean colour under the
driven trajectory: the best a colour-only per-image road detector can do).

Writes `similarity_auc.md` (table), `similarity_auc.json`, `fig8_loc*.png` (paper Fig. 8 layout: satellite
patch, BEV per season and night; below each, its similarity image) into --out, and prints the table.

    python benchmarks/bench_similarity.py --out results/similarity [--scene default] [--locations 6]
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")  # before anything imports mujoco (the real-BEV section simulates)
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sim.realism.georegistration import warp_raster  # noqa: E402
from sim.realism.satellite import map_displacement  # noqa: E402
from sim.scenario import Season, TimeOfDay, load_scenario  # noqa: E402
from sim.world.appearance import render_ground  # noqa: E402
from sim.world.generate import generate_world  # noqa: E402
from sim.world.landcover import landcover_raster, trail_mask  # noqa: E402
from sim.world.model import LandCover  # noqa: E402
from sim.world.orthophoto import satellite_map  # noqa: E402
from simimap.geo import GeoRaster, MapCanvas  # noqa: E402
from simimap.similarity.config import BevSimilarityConfig, SatSimilarityConfig  # noqa: E402
from simimap.similarity.prototypes import polyline_pixels  # noqa: E402
from simimap.similarity.quality import roc_auc  # noqa: E402
from simimap.types import BevImage, Modality, Pose2  # noqa: E402

log = logging.getLogger("bench_similarity")

BEV_CONDITIONS = (
    ("summer", Season.SUMMER, TimeOfDay.DAY, Modality.RGB),
    ("autumn", Season.AUTUMN, TimeOfDay.DAY, Modality.RGB),
    ("winter", Season.WINTER, TimeOfDay.DAY, Modality.RGB),
    ("night IR", Season.SUMMER, TimeOfDay.NIGHT, Modality.IR),
)


def _colour_score(img: np.ndarray, ref_rgb: np.ndarray) -> np.ndarray:
    """-||rgb - ref|| (higher = closer to the road colour)."""
    return -np.linalg.norm(img.astype(np.float32) - ref_rgb.astype(np.float32), axis=-1)


def _mean_colour_at(img: np.ndarray, colrow: np.ndarray) -> np.ndarray:
    cr = np.rint(colrow).astype(int)
    h, w = img.shape[:2]
    ok = (cr[:, 0] >= 0) & (cr[:, 0] < w) & (cr[:, 1] >= 0) & (cr[:, 1] < h)
    cr = cr[ok]
    return img[cr[:, 1], cr[:, 0]].reshape(-1, 3).astype(np.float64).mean(axis=0)


def _auc_by_class(
    score: np.ndarray, truth: np.ndarray, cover: np.ndarray, region: np.ndarray, min_px: int = 500
) -> dict[str, float]:
    """ROC-AUC of trail pixels against the pixels of each other land-cover class alone, inside `region`: which
    surroundings the score confuses with the trail (classes with fewer than min_px pixels are left out)."""
    out = {}
    for k in LandCover:
        other = region & ~truth & (cover == k)
        if k != LandCover.TRAIL and other.sum() >= min_px:
            out[k.name.lower()] = roc_auc(score, truth, region & (truth | other))
    return out


def _corridor(canvas: MapCanvas, route_xy: np.ndarray, radius_m: float) -> np.ndarray:
    m = np.zeros(canvas.shape, np.uint8)
    px = np.rint(canvas.map_to_px(route_xy) * 16).astype(np.int32)
    cv2.polylines(m, [px.reshape(-1, 1, 2)], False, 1, int(2 * radius_m / canvas.m_per_px), cv2.LINE_8, 4)
    return m.astype(bool)


def _to_rgb_vis(sim: np.ndarray) -> np.ndarray:
    v = cv2.applyColorMap(np.clip(sim * 255, 0, 255).astype(np.uint8), cv2.COLORMAP_JET)
    return cv2.cvtColor(v, cv2.COLOR_BGR2RGB)


def _label(img: np.ndarray, text: str) -> np.ndarray:
    out = img.copy()
    cv2.putText(out, text, (8, 28), cv2.FONT_HERSHEY_SIMPLEX, 0.9, (0, 0, 0), 4, cv2.LINE_AA)
    cv2.putText(out, text, (8, 28), cv2.FONT_HERSHEY_SIMPLEX, 0.9, (255, 255, 255), 2, cv2.LINE_AA)
    return out


def _parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="default")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--locations", type=int, default=6)
    ap.add_argument("--corridor-m", type=float, default=40.0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--real-bev-frames", type=int, default=0, help="simulate this many frames per condition")
    ap.add_argument("--real-bev-scene", default="smoke")
    ap.add_argument("--schedule-frames", type=int, default=12, help="frames of the schedule (cost) drive")
    ap.add_argument("--weights", default=None, help="weights .pt (default: the shipped ones)")
    ap.add_argument(
        "--bev-scale", type=float, default=None, help="override BevSimilarityConfig.feature_scale"
    )
    return ap.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = _parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    import torch

    torch.set_num_threads(args.threads)
    from simimap.similarity.features import FeatureExtractor

    args.out.mkdir(parents=True, exist_ok=True)
    scenario = load_scenario(args.scene)
    world = generate_world(scenario)
    route = world.route_xy_map_m
    extractor = FeatureExtractor(args.weights)
    results: dict = {
        "scene": scenario.name,
        "seed": scenario.seed,
        "weights_sha256": extractor.weights_sha256,
        "locations": args.locations,
        "threads": args.threads,
    }
    sat_cfg = SatSimilarityConfig(weights_path=args.weights)
    results["satellite"], sat, sat_sim = _satellite_section(args, world, sat_cfg, extractor)
    bev_cfg = BevSimilarityConfig(weights_path=args.weights)
    if args.bev_scale is not None:
        bev_cfg = bev_cfg.model_copy(update={"feature_scale": args.bev_scale})
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(route, axis=0), axis=1))])
    yy, xx = np.mgrid[0:500, 0:500]
    disk = (xx - 249.5) ** 2 + (yy - 249.5) ** 2 <= 250.0**2  # LiDAR-like round footprint of the BEV
    results |= _bev_section(args, world, sat, sat_sim, cum, disk, bev_cfg, extractor)
    if args.real_bev_frames > 0:
        results["real_bev"] = _real_bev_section(args, bev_cfg, extractor)
    results["load_average"] = os.getloadavg()[0]
    results["schedules"] = _schedules(world, route, cum, bev_cfg, extractor, disk, args.schedule_frames)
    results["bev_cfg"] = bev_cfg.model_dump(mode="json")
    results["sat_cfg"] = sat_cfg.model_dump(mode="json")
    table = _table(results)
    (args.out / "similarity_auc.md").write_text(table, encoding="utf-8")
    (args.out / "similarity_auc.json").write_text(json.dumps(results, indent=2), encoding="utf-8")
    print(table)
    return 0


def satellite_truth(world, canvas: MapCanvas) -> np.ndarray:
    """(H,W) bool: the trails the satellite image shows, where it shows them: those of the capture-time world
    (world.at_capture(), before any world change), moved by the map's georegistration field when it has one."""
    truth = trail_mask(world.at_capture(), canvas)
    mr = world.scenario.realism.map_realism
    if mr.georegistration.enabled and not world.scenario.satellite.geotiff_path:
        moved = warp_raster(GeoRaster(truth.astype(np.uint8) * 255, canvas, world.geo), map_displacement(world, mr))
        truth = moved.pixels >= 128
    return truth


def _satellite_section(args, world, sat_cfg, extractor) -> tuple[dict, GeoRaster, GeoRaster]:
    """The global satellite road-similarity map scored over the route corridor: (its results, the satellite
    map, the similarity map)."""
    from simimap.similarity.satmap import compute_satellite_similarity

    route = world.prior_route_xy_map_m  # the localizer's route (digitised from the map in the field profile)
    route_len_km = float(np.linalg.norm(np.diff(route, axis=0), axis=1).sum()) / 1000
    t0 = time.perf_counter()
    sat = satellite_map(world)  # the scenario's: field-grade (misregistered too) under the field profile
    t_render = time.perf_counter() - t0
    t0, c0 = time.perf_counter(), time.process_time()
    sat_sim = GeoRaster(compute_satellite_similarity(sat, route, sat_cfg, extractor), sat.canvas, sat.geo)
    t_sat, cpu_sat = time.perf_counter() - t0, time.process_time() - c0
    sat_truth = satellite_truth(world, sat.canvas)
    corridor = _corridor(sat.canvas, route, args.corridor_m)
    route_px_sat = polyline_pixels(sat.canvas.map_to_px(route), 0.6 / sat.canvas.m_per_px)
    sat_road_rgb_global = _mean_colour_at(sat.pixels, route_px_sat)
    out = {
        "similarity_auc": roc_auc(sat_sim.pixels, sat_truth, corridor),
        "rgb_sat_road_auc": roc_auc(_colour_score(sat.pixels, sat_road_rgb_global), sat_truth, corridor),
        "map_px": list(sat.canvas.shape),
        "route_km": route_len_km,
        "render_s": t_render,
        "similarity_s": t_sat,
        "similarity_s_per_km": t_sat / route_len_km,
        "similarity_cpu_s": cpu_sat,
    }
    out["rgb_own_road_auc"] = out["rgb_sat_road_auc"]
    out["similarity_auc_by_class"] = _auc_by_class(
        sat_sim.pixels, sat_truth, landcover_raster(world, sat.canvas), corridor)
    log.info("satellite: %s", out)
    return out, sat, sat_sim


def _bev_section(args, world, sat, sat_sim, cum, disk, bev_cfg, extractor) -> dict:
    """BEV-like renders at `args.locations` points along the route, every condition: results per condition
    (means over the locations) and the median BEV similarity cost; writes one fig8_loc*.png per location."""
    route = world.route_xy_map_m
    stations = np.linspace(120.0, cum[-1] - 60.0, args.locations)
    per: dict[str, dict[str, list]] = {
        c[0]: {"sim": [], "rgb_sat": [], "rgb_own": [], "by_class": []} for c in BEV_CONDITIONS
    }
    bev_ms: list[float] = []
    for li, s_m in enumerate(stations):
        fig = _bev_location(world, sat, sat_sim, route, cum, s_m, disk, bev_cfg, extractor, per, bev_ms)
        cv2.imwrite(str(args.out / f"fig8_loc{li}.png"), cv2.cvtColor(fig, cv2.COLOR_RGB2BGR))
        log.info("location %d (%.0f m): %s", li, s_m, {k: round(v["sim"][-1], 3) for k, v in per.items()})
    out: dict = {}
    for name, d in per.items():
        out[name] = {
            "similarity_auc": float(np.mean(d["sim"])),
            "similarity_auc_min": float(np.min(d["sim"])),
            "rgb_sat_road_auc": float(np.mean(d["rgb_sat"])),
            "rgb_own_road_auc": float(np.mean(d["rgb_own"])),
            "similarity_auc_by_class": {  # mean over the locations where the class is present
                k.name.lower(): float(np.mean(v)) for k in LandCover
                if (v := [b[k.name.lower()] for b in d["by_class"] if k.name.lower() in b])
            },
        }
    out["bev_ms_per_frame"] = float(np.median(bev_ms))
    return out


def _bev_location(world, sat, sat_sim, route, cum, s_m, disk, bev_cfg, extractor, per, bev_ms) -> np.ndarray:
    """One location `s_m` metres along the route: scores of every condition appended to `per`, BEV similarity
    times to `bev_ms`; returns the Fig. 8 panel (satellite and each condition, their similarity below)."""
    from simimap.similarity.bev_similarity import BevSimilarity

    i = int(np.searchsorted(cum, s_m))
    centre = route[i]
    canvas = MapCanvas.around(centre, 500, 0.2)
    truth = trail_mask(world, canvas)
    cover = landcover_raster(world, canvas)
    # north-up BEV: a vehicle yaw of +90 deg (facing north) makes BevImage's image-up the map's north
    pose = Pose2(float(centre[0]), float(centre[1]), np.pi / 2)
    past = route[(cum >= s_m - 100.0) & (cum <= s_m)]
    sat_patch = sat.pixels[_window(sat.canvas, canvas)]
    sat_sim_patch = sat_sim.pixels[_window(sat.canvas, canvas)]
    sat_road_rgb = _mean_colour_at(sat_patch, polyline_pixels(canvas.map_to_px(past), 3.0))
    row_imgs = [_label(sat_patch, "satellite")]
    row_sims = [_to_rgb_vis(sat_sim_patch)]
    for name, season, tod, modality in BEV_CONDITIONS:
        img = render_ground(world, canvas, season, tod, modality)
        img = np.where(disk[..., None], img, 0).astype(np.uint8)
        bev = BevImage(0.0, img, disk, pose, 0.2)
        bs = BevSimilarity(bev_cfg, extractor)
        t0 = time.perf_counter()
        sim = bs.update(bev, past)
        bev_ms.append(1000 * (time.perf_counter() - t0))
        own = _mean_colour_at(img, polyline_pixels(bev.odom_to_px(past), 3.0))
        per[name]["sim"].append(roc_auc(sim, truth, disk))
        per[name]["rgb_sat"].append(roc_auc(_colour_score(img, sat_road_rgb), truth, disk))
        per[name]["rgb_own"].append(roc_auc(_colour_score(img, own), truth, disk))
        per[name]["by_class"].append(_auc_by_class(sim, truth, cover, disk))
        row_imgs.append(_label(img, name))
        row_sims.append(_to_rgb_vis(sim))
    return np.vstack([np.hstack(row_imgs), np.hstack(row_sims)])


def _real_bev_section(args, bev_cfg, extractor) -> dict:
    """Real BEV images from the simulator per condition (real_bev_conditions); writes fig8_real_bev.png."""
    real = real_bev_conditions(args.real_bev_scene, args.real_bev_frames, 10, bev_cfg, extractor)
    tiles = [[], []]
    real.pop("_world"), real.pop("_pose", None)
    for name, d in real.items():
        if d["images"] is not None:
            img, sim_img, _ = d.pop("images")
            tiles[0].append(_label(img, f"real BEV {name}"))
            tiles[1].append(_to_rgb_vis(sim_img))
        else:
            d.pop("images")
    if tiles[0]:
        fig = np.vstack([np.hstack(tiles[0]), np.hstack(tiles[1])])
        cv2.imwrite(str(args.out / "fig8_real_bev.png"), cv2.cvtColor(fig, cv2.COLOR_RGB2BGR))
    return {"scene": args.real_bev_scene, **real}


def _schedules(world, route, cum, bev_cfg, extractor, disk, n_frames: int) -> list[dict]:
    """Cost and accuracy of BEV similarity schedules on a drive: n_frames summer BEVs 0.5 m apart (5 m/s at
    10 Hz), each schedule fed the same frames; ms/frame amortized over the drive, mean AUC over its frames."""
    from simimap.similarity.bev_similarity import BevSimilarity

    s_start = float(cum[-1]) / 2
    frames = []
    for k in range(n_frames):
        s_m = s_start + 0.5 * k
        i = int(np.searchsorted(cum, s_m))
        # the vehicle's pose between route points (interpolated), heading along the route
        a, b = route[max(i - 1, 0)], route[i]
        t = (s_m - cum[max(i - 1, 0)]) / max(cum[i] - cum[max(i - 1, 0)], 1e-9)
        centre = a + t * (b - a)
        canvas = MapCanvas.around(centre, 500, 0.2)
        img = render_ground(world, canvas, Season.SUMMER, TimeOfDay.DAY, Modality.RGB)
        img = np.where(disk[..., None], img, 0).astype(np.uint8)
        past = np.vstack([route[(cum >= s_m - 100.0) & (cum < s_m)], centre[None]])
        bev = BevImage(0.1 * k, img, disk, Pose2(float(centre[0]), float(centre[1]), np.pi / 2), 0.2)
        frames.append((bev, past, trail_mask(world, canvas)))
    out = []
    for scale, every in ((0.5, 1), (0.5, 2), (0.5, 3), (1.0, 1), (1.0, 3)):
        cfg = bev_cfg.model_copy(update={"feature_scale": scale, "feature_every_n_frames": every})
        bs = BevSimilarity(cfg, extractor)
        bs.update(*frames[0][:2])  # warm-up (first frame always runs the network)
        bs.reset()
        t0, c0 = time.perf_counter(), time.process_time()
        sims = [bs.update(bev, past) for bev, past, _ in frames]
        ms = 1000 * (time.perf_counter() - t0) / len(frames)
        cpu_ms = 1000 * (time.process_time() - c0) / len(frames)
        aucs = [roc_auc(sim, truth, disk) for sim, (_, _, truth) in zip(sims, frames, strict=True)]
        out.append(
            {
                "feature_scale": scale,
                "every_n_frames": every,
                "ms_per_frame": ms,
                "cpu_ms_per_frame": cpu_ms,
                "auc_mean": float(np.mean(aucs)),
                "auc_min": float(np.min(aucs)),
            }
        )
        log.info("schedule %s", out[-1])
    return out


def real_bev_conditions(scene: str, n_frames: int, every: int, bev_cfg, extractor, score_from: int = 50) -> dict:
    """Real BEV images: the simulator drives `scene` for n_frames LiDAR periods per condition; BevBuilder
    (simimap.bev) builds the BEV from the simulated LiDAR + cameras (RGB by day, IR at night) with the true
    poses as odometry (this isolates the similarity stage from odometry drift); BevSimilarity runs on every
    frame (prototypes carried along the drive); every `every`-th frame from `score_from` on (the BEV needs a
    few seconds of driving to fill) is scored against the true trail mask resampled into the vehicle-aligned
    BEV, over its observed pixels."""
    from sim.simulation import Simulation
    from simimap.bev import BevBuilder, BevConfig
    from simimap.similarity.bev_similarity import BevSimilarity
    from simimap.types import Health, OdometryOutput, pose2_from_matrix

    out: dict = {}
    base = load_scenario(scene)
    world = generate_world(base)
    for name, season, tod, modality in BEV_CONDITIONS:
        sc = base.with_overrides(**{"drive.season": season.value, "drive.time_of_day": tod.value})
        sim = Simulation(sc, world=world)
        builder = BevBuilder(sim.rig, BevConfig(modality=modality))
        bs = BevSimilarity(bev_cfg, extractor)
        prev, traj, aucs, aucs_rgb, shown = None, [], [], [], None
        for k in range(n_frames):
            if sim.done:
                break
            frame = sim.step_frame()
            T = frame.truth.T_map_base
            p = pose2_from_matrix(T)
            delta = prev.between(p) if prev is not None else type(p)(0.0, 0.0, 0.0)
            odom = OdometryOutput(frame.t_s, T, delta, np.eye(3) * 1e-6, Health.OK)
            prev = p
            traj.append([p.x_m, p.y_m])
            bev = builder.update(frame, odom)
            sim_img = bs.update(bev, np.asarray(traj))
            if k >= score_from and (k - score_from) % every == 0:
                h, w = bev.observed.shape
                cr = np.stack(np.meshgrid(np.arange(w), np.arange(h)), axis=-1).astype(np.float64)
                xy = bev.px_to_odom(cr)  # odom = map here
                canvas = MapCanvas.around(np.array([p.x_m, p.y_m]), 760, bev.m_per_px)
                tm = trail_mask(world, canvas)
                ij = np.rint(canvas.map_to_px(xy)).astype(int)
                truth = tm[np.clip(ij[..., 1], 0, 759), np.clip(ij[..., 0], 0, 759)]
                aucs.append(roc_auc(sim_img, truth, bev.observed))
                own = _mean_colour_at(bev.pixels, polyline_pixels(bev.odom_to_px(np.asarray(traj)), 3.0))
                aucs_rgb.append(roc_auc(_colour_score(bev.pixels, own), truth, bev.observed))
                shown = (bev.pixels.copy(), sim_img, truth)
                out.setdefault("_pose", {})[name] = p
        out[name] = {
            "similarity_auc": float(np.mean(aucs)) if aucs else float("nan"),
            "rgb_own_road_auc": float(np.mean(aucs_rgb)) if aucs_rgb else float("nan"),
            "frames_scored": len(aucs),
            "observed_fraction": float(bev.observed.mean()),
            "images": shown,
        }
        log.info("real BEV %s: %s", name, {k: v for k, v in out[name].items() if k != "images"})
    out["_world"] = world
    return out


def _window(big: MapCanvas, small: MapCanvas) -> tuple[slice, slice]:
    c0, r0 = np.rint(big.map_to_px(np.array([small.x_min_m, small.y_max_m])) + 0.5).astype(int)
    if c0 < 0 or r0 < 0 or c0 + small.width_px > big.width_px or r0 + small.height_px > big.height_px:
        raise ValueError("BEV canvas reaches outside the satellite map; use locations farther from the ends")
    return slice(r0, r0 + small.height_px), slice(c0, c0 + small.width_px)


def _table(r: dict) -> str:
    lines = [
        f"Road-similarity ROC-AUC vs the true trail mask — scene `{r['scene']}` (seed {r['seed']}), "
        f"{r['locations']} BEV locations, weights {r['weights_sha256'][:12]}",
        "",
        "| condition | similarity space | RGB: dist. to satellite road colour "
        "| RGB: dist. to own road colour |",
        "|---|---|---|---|",
    ]
    for name in ["satellite"] + [c[0] for c in BEV_CONDITIONS]:
        d = r[name]
        lines.append(
            f"| {name} | {d['similarity_auc']:.3f} | {d['rgb_sat_road_auc']:.3f} | "
            f"{d['rgb_own_road_auc']:.3f} |"
        )
    classes = [k.name.lower() for k in LandCover if k != LandCover.TRAIL]
    lines += [
        "",
        "Similarity space, trail against each land cover alone (which surroundings it confuses with the trail;",
        "mean over the locations where the class covers at least 500 px):",
        "",
        "| condition | " + " | ".join(c.replace("_", " ") for c in classes) + " |",
        "|---|" + "---|" * len(classes),
    ]
    for name in ["satellite"] + [c[0] for c in BEV_CONDITIONS]:
        by = r[name]["similarity_auc_by_class"]
        lines.append(f"| {name} | " + " | ".join(f"{by[c]:.3f}" if c in by else "—" for c in classes) + " |")
    s = r["satellite"]
    lines += [
        "",
        f"Satellite similarity map: {s['map_px'][1]}x{s['map_px'][0]} px, route {s['route_km']:.2f} km, "
        f"{s['similarity_s']:.1f} s wall ({s['similarity_s_per_km']:.1f} s/km; "
        f"{s['similarity_cpu_s']:.1f} s CPU) "
        f"on {r['threads']} threads, load average {r['load_average']:.1f}. "
        f"BEV similarity (500x500, feature_scale {r['bev_cfg']['feature_scale']}, network every frame): "
        f"{r['bev_ms_per_frame']:.0f} ms/frame (median).",
        "",
        "BEV similarity schedules on a summer drive (frames 0.5 m apart; features every n-th frame, the last",
        "similarity image warped to the current pose in between):",
        "",
        "| feature scale | network every n frames | wall ms/frame (amortized) | CPU ms/frame "
        "| AUC mean | AUC min |",
        "|---|---|---|---|---|---|",
    ]
    for d in r["schedules"]:
        lines.append(
            f"| {d['feature_scale']} | {d['every_n_frames']} | {d['ms_per_frame']:.0f} | "
            f"{d['cpu_ms_per_frame']:.0f} | {d['auc_mean']:.3f} | {d['auc_min']:.3f} |"
        )
    lines.append("")
    if "real_bev" in r:
        rb = r["real_bev"]
        lines += [
            "Real BEV images (simimap.bev.BevBuilder on simulated LiDAR + cameras, "
            f"scene `{rb['scene']}`, true poses as odometry):",
            "",
            "| condition | similarity space | RGB: dist. to own road colour | frames scored | observed |",
            "|---|---|---|---|---|",
        ]
        for name, d in rb.items():
            if name == "scene":
                continue
            lines.append(
                f"| {name} | {d['similarity_auc']:.3f} | {d['rgb_own_road_auc']:.3f} | "
                f"{d['frames_scored']} | {d['observed_fraction']:.2f} |"
            )
        lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
