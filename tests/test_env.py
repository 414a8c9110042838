"""UGVEnv: gymnasium's checker, determinism, spaces, truth only in info, episode ends, vector envs (spawn)."""

from __future__ import annotations

import functools
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import sim
from sim.env import UGVEnv

# Smoke scene, small sensors so the tests stay fast.
SMALL = {"sensors.lidar.beams": 16, "sensors.lidar.azimuth_steps": 128,
         "sensors.camera.width_px": 64, "sensors.camera.height_px": 40}


@pytest.fixture(scope="module")
def env():
    e = gymnasium.make(sim.ENV_ID, scene="smoke", overrides=SMALL, render_mode="rgb_array")
    yield e
    e.close()


def test_env_checker_passes(env):
    check_env(env.unwrapped, skip_render_check=False)


def test_same_seed_same_observations(env):
    def run(seed):
        obs, _ = env.reset(seed=seed)
        out = [obs]
        for _ in range(3):
            obs, *_ = env.step(np.array([0.1, 3.0], np.float32))
            out.append(obs)
        return out

    a, b, c = run(5), run(5), run(6)
    for x, y in zip(a, b, strict=True):
        for k in x:
            assert np.array_equal(x[k], y[k]), k
    assert not np.array_equal(a[-1]["lidar_range_m"], c[-1]["lidar_range_m"])


def test_observation_contents_and_truth_only_in_info(env):
    obs, info = env.reset(seed=1)
    assert env.observation_space.contains(obs)
    rig = env.unwrapped.rig
    assert obs["lidar_range_m"].shape == (16, 128)
    valid = obs["lidar_valid"].astype(bool)
    assert valid.sum() > 100 and np.all(obs["lidar_range_m"][~valid] == 0)
    frame = env.unwrapped.frame
    assert valid.sum() == len(frame.scan.ring)
    # The IMU slots hold the frame's samples; just after the reset the vehicle settles on its suspension, so the
    # accelerometer reads +g up to within that motion (0.30 m/s^2 on mujoco 4.2; 1 m/s^2 allowed).
    n = int(obs["imu_valid"].sum())
    assert n == len(frame.imu) >= 18
    np.testing.assert_allclose(obs["imu_accel_m_s2"][:n], frame.imu.accel_m_s2, rtol=1e-6, atol=1e-5)
    np.testing.assert_allclose(obs["imu_gyro_rad_s"][:n], frame.imu.gyro_rad_s, rtol=1e-6, atol=1e-6)
    assert abs(np.linalg.norm(obs["imu_accel_m_s2"][:n], axis=1).mean() - 9.81) < 1.0
    assert obs["gnss_valid"][0] == 1 and abs(obs["gnss"][0] - frame.gnss.lat_deg) == 0
    for c in rig.cameras:
        assert obs[c.name].shape == (c.height_px, c.width_px, 3)
    # field profile: an image comes with the frame in which its exposure ends, so the first frame has none
    assert not obs["camera_valid"].any() and not frame.images
    # No truth in the observation; it is in info.
    assert not any("truth" in k for k in obs)
    np.testing.assert_array_equal(info["truth_T_map_base"], frame.truth.T_map_base)
    assert info["truth_T_map_base"].shape == (4, 4)
    # Fresh arrays every step.
    obs2, *_ = env.step(env.action_space.sample())
    for k in obs:
        assert not np.shares_memory(obs[k], obs2[k]), k
    assert obs2["camera_valid"].all() and env.observation_space.contains(obs2)


def test_progress_reward_and_autopilot_termination():
    e = UGVEnv(scene="smoke", autopilot=True, render_mode="rgb_array",
               overrides=SMALL | {"sensors.cameras_enabled": False}, max_episode_s=2.0)
    e.reset(seed=0)
    total, steps, done = 0.0, 0, False
    while not done:
        _, r, term, trunc, info = e.step(e.action_space.sample())  # ignored: the follower drives
        total += r
        steps += 1
        done = term or trunc
    assert trunc and not term and steps == 19  # 2 s at 10 Hz, the first frame came from reset
    # The follower accelerates towards 5 m/s: some metres of progress, all of it counted by the reward.
    assert 1.0 < total < 10.0 and abs(total - info["progress_m"]) < 0.5
    img = e.render()  # no cameras: a top-down image of the LiDAR points
    assert img.shape == (400, 400, 3) and img.dtype == np.uint8 and (img.sum(axis=2) > 0).sum() > 200
    with pytest.raises(RuntimeError, match="reset"):
        e.step(e.action_space.sample())
    e.close()


def test_bad_arguments():
    with pytest.raises(ValueError, match="render_mode"):
        UGVEnv(scene="smoke", render_mode="human")
    with pytest.raises(ValueError, match="unknown key"):
        UGVEnv(scene="smoke", overrides={"sensors.lidar.nope": 1})


@pytest.mark.slow  # 9-12 s on an idle 2-core machine, 35 s when it is busy: too long for one test in CI
def test_async_vector_env_with_spawn():
    fns = [functools.partial(UGVEnv, scene="smoke", overrides=SMALL) for _ in range(2)]
    venv = gymnasium.vector.AsyncVectorEnv(fns, context="spawn")
    try:
        obs, _ = venv.reset(seed=[1, 2])
        assert obs["lidar_range_m"].shape == (2, 16, 128)
        for _ in range(3):
            obs, r, term, trunc, _ = venv.step(venv.action_space.sample())
        assert obs["rgb_front"].shape[0] == 2 and obs["rgb_front"].any()  # each worker rendered
        assert not np.array_equal(obs["imu_gyro_rad_s"][0], obs["imu_gyro_rad_s"][1])  # own seeds
    finally:
        venv.close()
