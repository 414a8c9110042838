"""NCC (paper eq. 3): known-answer shift/rotation recovery, fast == reference on the same discretization,
dense scan == reference, masking and multi-channel sums."""

from __future__ import annotations

import numpy as np
import pytest
from synthetic_maps import bev_from_map, rgb_map, trail_network

from simimap.geo import GeoRaster, MapCanvas
from simimap.matching import (
    NccMatcher,
    ncc_dense,
    ncc_fast,
    patch_affine,
    snap_poses,
    warp_patch,
)
from simimap.reference import ncc_reference

M = 0.2


@pytest.fixture(scope="module")
def sim_map() -> GeoRaster:
    return trail_network(np.random.default_rng(0), size_m=160.0)


def test_patch_geometry_matches_bev_convention():
    """Image up = vehicle forward, image left = vehicle left, centre at ((W-1)/2, (H-1)/2)."""
    canvas = MapCanvas.around(np.zeros(2), 100, 1.0)
    pose = np.array([3.0, -2.0, np.pi / 2])  # heading north
    A = patch_affine(canvas, pose, (11, 11), 1.0)
    centre = A @ np.array([5.0, 5.0, 1.0])
    np.testing.assert_allclose(centre, canvas.map_to_px(pose[:2]))
    up = A @ np.array([5.0, 0.0, 1.0])  # 5 px forward = 5 m north: row decreases by 5
    np.testing.assert_allclose(up, canvas.map_to_px(pose[:2] + [0.0, 5.0]))
    left = A @ np.array([0.0, 5.0, 1.0])  # 5 px left of a north-facing vehicle = 5 m west
    np.testing.assert_allclose(left, canvas.map_to_px(pose[:2] + [-5.0, 0.0]))


def test_warp_of_a_single_bright_pixel():
    canvas = MapCanvas.around(np.zeros(2), 41, M)  # odd: a pixel centre on the origin
    img = np.zeros(canvas.shape, np.float32)
    target = np.array([1.0, 0.6])  # 1 m east, 0.6 m north of the origin
    c, r = np.round(canvas.map_to_px(target)).astype(int)
    img[r, c] = 1.0
    raster = GeoRaster(img, canvas, None)
    patch = warp_patch(raster, np.array([0.0, 0.0, 0.0]), (21, 21), M)[..., 0]  # heading east
    rr, cc = np.unravel_index(np.argmax(patch), patch.shape)
    # east = forward = up (row 10 - 5), north = left (col 10 - 3)
    assert (rr, cc) == (5, 7)


def test_ncc_is_eq3_on_the_observed_pixels(sim_map):
    rng = np.random.default_rng(1)
    pose = np.array([2.0, -3.0, 0.3])
    bev, obs = bev_from_map(sim_map, pose, 81, M, rng)
    s = warp_patch(sim_map, pose, obs.shape, M)[..., 0].astype(np.float64)
    g = bev.astype(np.float64)
    expect = np.sum(g * s * obs) / np.sqrt(np.sum(g * g * obs) * np.sum(s * s * obs))
    assert ncc_reference(sim_map, bev, obs, pose, M)[0] == pytest.approx(expect, rel=1e-9)
    # unobserved pixels are ignored: garbage there changes nothing
    junk = np.where(obs, bev, 50.0).astype(np.float32)
    assert ncc_reference(sim_map, junk, obs, pose, M)[0] == pytest.approx(expect, rel=1e-9)
    assert ncc_fast(sim_map, junk, obs, snap_poses(pose, 0.2, M), M)[0] == pytest.approx(
        ncc_reference(sim_map, bev, obs, snap_poses(pose, 0.2, M), M)[0], rel=1e-6
    )  # float32 row sums


def test_ncc_recovers_known_shift_and_rotation(sim_map):
    rng = np.random.default_rng(2)
    true = np.array([4.0, 6.0, np.deg2rad(35.0)])
    bev, obs = bev_from_map(sim_map, true, 151, M, rng, hole_fraction=0.4)
    grid = np.array(
        [
            true + [dx, dy, np.deg2rad(da)]
            for dx in np.arange(-2.0, 2.01, 0.4)
            for dy in np.arange(-2.0, 2.01, 0.4)
            for da in (-3, -1.5, 0, 1.5, 3)
        ]
    )
    for score in (ncc_reference, ncc_fast):
        r = score(sim_map, bev, obs, grid, M)
        best = grid[np.argmax(r)]
        assert np.hypot(*(best[:2] - true[:2])) < 0.3, score.__name__
        assert abs(best[2] - true[2]) < np.deg2rad(0.8), score.__name__


def test_fast_equals_reference_on_snapped_poses(sim_map):
    rng = np.random.default_rng(3)
    true = np.array([-5.0, 3.0, 1.2])
    bev, obs = bev_from_map(sim_map, true, 101, M, rng)
    poses = true + np.column_stack([rng.normal(0, 2.0, (60, 2)), rng.normal(0, np.deg2rad(1.0), 60)])
    snapped = snap_poses(poses, 0.2, M)
    assert np.max(np.hypot(*(snapped[:, :2] - poses[:, :2]).T)) <= M / np.sqrt(2) + 1e-9
    assert np.max(np.abs(snapped[:, 2] - poses[:, 2])) <= np.deg2rad(0.1) + 1e-12
    fast = ncc_fast(sim_map, bev, obs, poses, M, yaw_bin_deg=0.2)
    ref = ncc_reference(sim_map, bev, obs, snapped, M)
    np.testing.assert_allclose(fast, ref, atol=1e-6)
    # and close to the unsnapped reference (the discretization costs little)
    np.testing.assert_allclose(fast, ncc_reference(sim_map, bev, obs, poses, M), atol=0.02)
    assert NccMatcher(sim_map, "fast").score(bev, obs, poses, M) == pytest.approx(fast)


def test_fast_equals_reference_rgb_multichannel(sim_map):
    rng = np.random.default_rng(4)
    rgb = rgb_map(sim_map, rng)
    true = np.array([1.0, 1.0, -0.7])
    bev, obs = bev_from_map(rgb, true, 61, M, rng)
    assert bev.shape == (61, 61, 3)
    poses = true + np.column_stack([rng.normal(0, 1.0, (20, 2)), rng.normal(0, 0.01, 20)])
    fast = ncc_fast(rgb, bev, obs, poses, M)
    np.testing.assert_allclose(fast, ncc_reference(rgb, bev, obs, snap_poses(poses, 0.2, M), M), atol=1e-6)
    # channels are summed: 3x the same channel gives the single-channel NCC
    grey = GeoRaster(rgb.pixels[..., 0], rgb.canvas, rgb.geo)
    g3 = GeoRaster(np.repeat(rgb.pixels[..., :1], 3, axis=2), rgb.canvas, rgb.geo)
    b1 = bev[..., 0]
    np.testing.assert_allclose(
        ncc_fast(g3, np.repeat(b1[..., None], 3, 2), obs, poses, M),
        ncc_fast(grey, b1, obs, poses, M),
        atol=1e-9,
    )


def test_dense_scan_equals_reference_and_finds_pose(sim_map):
    rng = np.random.default_rng(5)
    true = np.array([0.0, -4.0, 0.5])
    bev, obs = bev_from_map(sim_map, true, 81, M, rng)
    ncc, poses = ncc_dense(sim_map, bev, obs, true[:2] + [1.1, -0.7], np.array([0.48, 0.5, 0.52]), 12, M)
    assert ncc.shape == (3, 25, 25) and poses.shape == (3, 25, 25, 3)
    ref = ncc_reference(sim_map, bev, obs, poses.reshape(-1, 3), M)
    np.testing.assert_allclose(ncc.ravel(), ref, atol=1e-5)
    best = poses[np.unravel_index(np.argmax(ncc), ncc.shape)]
    assert np.hypot(*(best[:2] - true[:2])) < 0.25 and best[2] == pytest.approx(0.5)


def test_bad_inputs(sim_map):
    bev = np.zeros((11, 11), np.float32)
    with pytest.raises(ValueError, match="observed mask"):
        ncc_reference(sim_map, bev, np.ones((10, 11), bool), np.zeros(3), M)
    with pytest.raises(ValueError, match="channel"):
        ncc_fast(sim_map, np.zeros((11, 11, 3), np.float32), np.ones((11, 11), bool), np.zeros(3), M)
    with pytest.raises(ValueError, match=r"\(N,3\)"):
        ncc_fast(sim_map, bev, np.ones((11, 11), bool), np.zeros((4, 2)), M)
    # nothing observed: NCC 0, not NaN
    assert ncc_fast(sim_map, bev, np.zeros((11, 11), bool), np.zeros(3), M)[0] == 0.0


def test_more_than_four_channels(sim_map):
    """Feature-like images (C > 4, beyond one OpenCV warp) are warped per channel and summed the same way."""
    rng = np.random.default_rng(6)
    five = GeoRaster(
        np.stack([sim_map.pixels * (1 + 0.1 * k) for k in range(5)], axis=2), sim_map.canvas, None
    )
    true = np.array([2.0, 1.0, 0.2])
    bev = warp_patch(five, true, (41, 41), M)
    obs = rng.random((41, 41)) > 0.3
    poses = true + np.column_stack([rng.normal(0, 1.0, (8, 2)), np.zeros(8)])
    np.testing.assert_allclose(
        ncc_fast(five, bev, obs, poses, M),
        ncc_reference(five, bev, obs, snap_poses(poses, 0.2, M), M),
        atol=1e-6,
    )


@pytest.mark.parametrize("rgb", [False, True])
def test_zero_mean_option_fast_dense_reference_agree(sim_map, rgb):
    """The ZNCC option: per-channel means over observed pixels removed; invariant to a gain and offset of the
    BEV; the three evaluations agree."""
    rng = np.random.default_rng(7)
    raster = rgb_map(sim_map, rng) if rgb else sim_map
    true = np.array([-2.0, 2.0, 0.9])
    bev, obs = bev_from_map(raster, true, 61, M, rng)
    poses = true + np.column_stack([rng.normal(0, 1.0, (15, 2)), rng.normal(0, 0.01, 15)])
    snapped = snap_poses(poses, 0.2, M)
    ref = ncc_reference(raster, bev, obs, snapped, M, zero_mean=True)
    np.testing.assert_allclose(ncc_fast(raster, bev, obs, poses, M, zero_mean=True), ref, atol=1e-5)
    s = warp_patch(raster, snapped[0], obs.shape, M).astype(np.float64)
    g = _hwc(bev).astype(np.float64)
    g0 = (g - g[obs].mean(axis=0)) * obs[..., None]
    s0 = (s - s[obs].mean(axis=0)) * obs[..., None]
    assert ref[0] == pytest.approx(np.sum(g0 * s0) / np.sqrt(np.sum(g0**2) * np.sum(s0**2)), rel=1e-9)
    brighter = np.where(obs if bev.ndim == 2 else obs[..., None], 2.0 * bev + 7.0, 0.0).astype(np.float32)
    # invariant to gain and offset (up to the float32 rounding of the brightened input)
    np.testing.assert_allclose(ncc_fast(raster, brighter, obs, poses, M, zero_mean=True), ref, atol=1e-4)
    ncc, dp = ncc_dense(raster, bev, obs, true[:2], np.array([0.9]), 4, M, zero_mean=True)
    np.testing.assert_allclose(
        ncc.ravel(), ncc_reference(raster, bev, obs, dp.reshape(-1, 3), M, True), atol=1e-5
    )


def _hwc(a: np.ndarray) -> np.ndarray:
    return a[..., None] if a.ndim == 2 else a
