"""metarobo/Walker-v0: checkers, registration, determinism, bad actions, batched envs, envelope."""

import dataclasses
import math
import subprocess
import sys
from pathlib import Path

import gymnasium
import numpy as np
import pytest
import torch

import envs
from envs.bench import bench_env
from envs.vector import WalkerSB3VecEnv, WalkerVectorEnv
from envs.walker import WalkerBatch, WalkerEnv, WalkerSettings, load_gait_map
from metarobo.hardware.limits import XLA_5_55_1250

ROOT = Path(__file__).resolve().parents[1]


def test_env_passes_gymnasium_and_sb3_checkers():
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    check_env(WalkerEnv(render_mode="rgb_array"), skip_render_check=False)
    sb3_check_env(WalkerEnv(), warn=True)


def test_registered_ids_make_envs():
    env = gymnasium.make(envs.WALKER_ID, render_mode="rgb_array")
    obs, _ = env.reset(seed=0)
    assert obs.shape == (9,) and obs.dtype == np.float32
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    vec = gymnasium.make_vec(envs.WALKER_ID, num_envs=3, vectorization_mode="vector_entry_point")
    assert isinstance(vec.unwrapped, WalkerVectorEnv) and vec.reset(seed=0)[0].shape == (3, 9)
    code = "import gymnasium, sys; e = gymnasium.make('envs:metarobo/Walker-v0'); e.reset(seed=1); print(type(e.unwrapped).__name__)"
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120, check=False)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "WalkerEnv"


def _rollout(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for a in actions:
        obs, r, _, _, info = env.step(a)
        out.append(np.append(obs, [r, info["x_mm"]]))
    return out


def test_reset_seed_is_deterministic_and_seeds_differ():
    acts = np.random.default_rng(0).uniform(-1, 1, (30, 2)).astype(np.float32)
    a, b, c = _rollout(WalkerEnv(), 3, acts), _rollout(WalkerEnv(), 3, acts), _rollout(WalkerEnv(), 4, acts)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not np.array_equal(a[0], c[0])


def test_bad_actions_are_clipped_and_counted():
    env = WalkerEnv()
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([5.0, -7.0], dtype=np.float32))
    assert info["n_clipped_actions"] == 2
    ref = WalkerEnv()
    ref.reset(seed=0)
    assert ref.step(np.array([1.0, -1.0], dtype=np.float32))[4]["frequency_hz"] == info["frequency_hz"]
    obs, r, _, _, info = env.step(np.array([np.nan, 0.5]))
    assert info["n_clipped_actions"] == 3 and np.isfinite(obs).all() and math.isfinite(r)


def test_actions_map_inside_the_stage_envelope():
    env = WalkerEnv()
    env.reset(seed=0)
    s, lim = env.settings, XLA_5_55_1250
    accel = lim.accel_limit_mm_s2(s.moving_mass_g)
    grid = np.stack(np.meshgrid(np.linspace(-1, 1, 41), np.linspace(-1, 1, 11)), -1).reshape(-1, 2).astype(np.float32)
    env.batch._actuation(torch.from_numpy(grid))
    f, a = env.batch.f_hz.double().numpy(), env.batch.amp_mm.double().numpy()
    assert (2 * np.pi * f * a <= lim.max_speed_mm_s * (1 + 1e-5)).all()
    assert ((4 * a * f) ** 2 / (2 * lim.triangle_turn_fraction * a) <= accel * (1 + 1e-5)).all()
    assert (a <= lim.half_travel_mm).all() and (a >= s.amplitude_min_mm - 1e-6).all()
    assert f.min() == pytest.approx(s.frequency_range_hz[0]) and f.max() == pytest.approx(s.frequency_range_hz[1])


def test_vector_envs_match_single_env_and_reset_in_the_same_step():
    kw = {"episode_time_s": 0.1}  # 5 steps of 20 ms
    acts = np.random.default_rng(1).uniform(-1, 1, (5, 3, 2)).astype(np.float32)
    vec = WalkerVectorEnv(num_envs=3, **kw)
    obs, _ = vec.reset(seed=10)
    singles = [WalkerEnv(**kw) for _ in range(3)]
    for i, e in enumerate(singles):
        np.testing.assert_array_equal(obs[i], e.reset(seed=10 + i)[0])
    # The full model in float32: a walker's rounding depends on its place in the batch (vector lanes
    # or the scalar tail), and the triangle's turns and floor contact amplify it (a turn that rounds
    # into the neighbouring step changes that step's strut velocity): rewards of single and batched
    # walkers differ by up to about 1 mm/s per step on rewards of +-40 mm/s (float64: 3e-4 mm/s).
    tol = {"rtol": 0.0, "atol": 2.0}
    for k in range(5):
        obs, rew, term, trunc, info = vec.step(acts[k])
        for i, e in enumerate(singles):
            o, r, _, _, _ = e.step(acts[k, i])
            np.testing.assert_allclose(rew[i], r, **tol)
            if k < 4:
                np.testing.assert_allclose(obs[i], o, **tol)
            else:
                np.testing.assert_allclose(info["final_obs"][i], o, **tol)
    assert trunc.all() and not term.any() and info["_final_obs"].all()
    sb3 = WalkerSB3VecEnv(num_envs=2, **kw)
    sb3.seed(5)
    first = sb3.reset()
    for _ in range(5):
        sb3.step_async(np.zeros((2, 2), dtype=np.float32))
        obs, rew, dones, infos = sb3.step_wait()
    assert dones.all() and all(i["TimeLimit.truncated"] for i in infos)
    assert all(i["terminal_observation"].shape == (9,) for i in infos)
    assert not np.array_equal(obs, np.stack([i["terminal_observation"] for i in infos]))  # reset happened
    assert first.shape == (2, 9)


def test_fall_terminates_with_penalty():
    gmap, _ = load_gait_map()
    fallen = dataclasses.replace(gmap, fallen=np.ones_like(gmap.fallen))
    batch = WalkerBatch(fallen, WalkerSettings(forward=-1.0), 2)
    batch.reset(torch.arange(2), torch.zeros(2), torch.zeros(2, 2))
    reward, _, term, _ = batch.step(torch.zeros(2, 2))
    assert term.all() and float(reward.max()) < -50


def test_full_model_walker_that_tips_over_terminates_with_penalty():
    env = WalkerEnv()
    env.reset(seed=0)
    b = env.batch
    psi = b.system.dofs.s_off[0] + 2  # the free strut's angle: the body's tilt
    b.z[0, psi] = 1.3  # rad, past the 60 degree limit
    _, reward, term, trunc, _ = env.step(np.zeros(2, dtype=np.float32))
    assert term and not trunc and reward < -50


def test_bench_env_reports_the_keys():
    res = bench_env(n_envs=8, n_steps=5, control_period_s=0.02, warmup_steps=2)
    assert {"steps_per_s_single", "steps_per_s_vector", "n_envs", "control_period_s"} <= set(res)
    assert res["n_envs"] == 8 and res["steps_per_s_vector"] > 0


def test_linear_learning_rate_schedule_from_the_config():
    from metarobo.errors import ConfigError
    from training.policy import sb3_kwargs

    kw = sb3_kwargs({"learning_rate": 3e-4, "learning_rate_final": 1e-5, "n_steps": 256})
    assert kw["n_steps"] == 256 and "learning_rate_final" not in kw
    assert kw["learning_rate"](1.0) == pytest.approx(3e-4) and kw["learning_rate"](0.0) == pytest.approx(1e-5)
    assert kw["learning_rate"](0.5) == pytest.approx(0.5 * (3e-4 + 1e-5))
    assert sb3_kwargs({"learning_rate": 3e-4}) == {"learning_rate": 3e-4}  # constant unless asked
    with pytest.raises(ConfigError, match="learning_rate_final"):
        sb3_kwargs({"learning_rate": 3e-4, "learning_rate_final": -1.0})


def test_forward_is_the_default_designs_direction_unless_given(tmp_path):
    """The default walker walks to -x (its config's velocity.forward), so the env rewards -x unless
    told otherwise; a config without a velocity section walks +x; a batch without a direction is refused."""
    from envs.walker import DEFAULT_CONFIG, design_forward
    from metarobo.errors import ConfigError

    assert WalkerEnv(model="map").settings.forward == -1.0
    assert WalkerEnv(model="map", forward=1.0).settings.forward == 1.0
    assert design_forward(WalkerSettings()).forward == -1.0
    plain = tmp_path / "walker.yaml"
    text = DEFAULT_CONFIG.read_text().replace("velocity: {n_cycles: 12, forward: -1}", "")
    plain.write_text(text.replace("../envs/data/", str(DEFAULT_CONFIG.parents[1] / "envs" / "data") + "/"))
    assert "velocity:" not in plain.read_text() and design_forward(WalkerSettings(), plain).forward == 1.0
    gmap, _ = load_gait_map()
    with pytest.raises(ConfigError, match="forward is None"):
        WalkerBatch(gmap, WalkerSettings(), 1)


def test_the_shipped_gait_map_reports_block_overlap_per_grid_point():
    gmap, _ = load_gait_map()
    overlap = np.asarray(gmap.meta["max_block_overlap_mm"])
    assert overlap.shape == gmap.velocity_mm_s.shape and (overlap >= 0).all() and np.isfinite(overlap).all()
