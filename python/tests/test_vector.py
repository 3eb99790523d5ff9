import threading

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.performance import benchmark_vector_step
from gymnasium.vector import AutoresetMode
from gymnasium.wrappers.vector import NormalizeObservation, RecordEpisodeStatistics

import gridnav
from gridnav import _core
from conftest import SMALL


def rollout(e, actions, seed):
    obs, _ = e.reset(seed=seed)
    out = [obs]
    rewards = []
    for a in actions:
        obs, r, _, _, _ = e.step(a)
        out.append(obs)
        rewards.append(r)
    return np.array(out), np.array(rewards)


def test_spaces_follow_gymnasiums_batch_helpers():
    e = gridnav.GridNavVectorEnv(5, preset="smoke", env=SMALL, backend="cpu")
    assert e.single_observation_space == gym.spaces.Box(0, 1, (8,), np.float32)
    assert e.single_action_space == gym.spaces.Discrete(4)
    assert e.observation_space == gym.vector.utils.batch_space(e.single_observation_space, 5)
    assert e.action_space == gym.spaces.MultiDiscrete([4] * 5)
    t = gridnav.GridNavVectorEnv(3, preset="smoke", env={"dynamics": "turtlebot"}, backend="cpu")
    assert t.single_action_space == gym.spaces.Discrete(2)
    obs, _ = t.reset(seed=0)
    t.action_space.seed(0)
    for _ in range(20):
        obs, *_ = t.step(t.action_space.sample())
        assert t.observation_space.contains(obs)


def test_make_vec_and_make():
    v = gym.make_vec("gridnav/GridNav-v0", num_envs=4096, preset="smoke", backend="cpu")
    obs, _ = v.reset(seed=0)
    assert obs.shape == (4096, 12) and obs.dtype == np.float32
    assert v.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    v.close()
    s = gym.make("gridnav/GridNav-v0", preset="smoke", backend="cpu")
    s.reset(seed=0)
    s.step(1)


@pytest.mark.parametrize("mode", list(AutoresetMode))
def test_same_seed_same_trajectory_and_parity_with_the_rust_path(backend, mode):
    n, t = 9, 20
    rng = np.random.default_rng(0)
    actions = rng.integers(0, 4, size=(t, n))
    e = gridnav.GridNavVectorEnv(n, preset="smoke", env=SMALL, backend=backend, autoreset_mode=AutoresetMode.SAME_STEP)
    obs, rewards = rollout(e, actions, seed=42)
    # Rust: kernels::env_reset then kernels::env_step, auto-reset in the kernel.
    want_obs, want_rewards = _core.kernel_env_step(
        n, 42, actions.astype(np.uint32).ravel(), preset="smoke", sections={"env": SMALL}
    )
    np.testing.assert_array_equal(obs[:t], want_obs)
    np.testing.assert_array_equal(rewards, want_rewards)
    # Again, on a new env, by seed list, and after other steps: the same.
    again = gridnav.GridNavVectorEnv(n, preset="smoke", env=SMALL, backend=backend, autoreset_mode=mode)
    again.reset(seed=1)
    again.step(actions[0])
    o2, r2 = rollout(again, actions[:6], seed=list(range(42, 42 + n)))
    np.testing.assert_array_equal(o2, obs[:7])
    np.testing.assert_array_equal(r2, rewards[:6])
    o3, _ = rollout(again, actions[:6], seed=43)
    assert not np.array_equal(o3, o2)


def test_seed_rules():
    e = gridnav.GridNavVectorEnv(3, preset="smoke", backend="cpu", seed=5)
    first, _ = e.reset()
    np.testing.assert_array_equal(first, e.reset(seed=5)[0])
    # A seed-less reset goes on to each env's next episode.
    assert not np.array_equal(e.reset()[0], first)
    with pytest.raises(ValueError, match="length must match num_envs=3"):
        e.reset(seed=[1, 2])
    # A seed per env: the same list, the same trajectories; env i's
    # trajectory is its seed's (the others keep theirs).
    a, _ = e.reset(seed=[5, 6, 99])
    np.testing.assert_array_equal(a, e.reset(seed=[5, 6, 99])[0])
    np.testing.assert_array_equal(e.reset(seed=[5, 6, 7])[0], e.reset(seed=5)[0])
    actions = np.random.default_rng(1).integers(0, 4, size=(40, 3))
    o1, _ = rollout(e, actions, seed=[5, 6, 99])
    o2, _ = rollout(e, actions, seed=5)
    np.testing.assert_array_equal(o1[:, :2], o2[:, :2])
    assert not np.array_equal(o1[:, 2], o2[:, 2])
    e.reset(seed=[None, None, 3])
    with pytest.raises(ValueError, match="seed must be in"):
        e.reset(seed=-1)
    with pytest.raises(TypeError, match="seed must be an int"):
        e.reset(seed=1.5)


def test_under_gymnasiums_wrappers():
    e = gridnav.GridNavVectorEnv(16, preset="smoke", env=SMALL, backend="cpu")
    w = NormalizeObservation(RecordEpisodeStatistics(e))
    w.reset(seed=0)
    w.action_space.seed(0)
    ends = 0
    for _ in range(3 * SMALL["max_steps"]):
        obs, r, term, trunc, info = w.step(w.action_space.sample())
        assert obs.shape == (16, 8)
        if "episode" in info:
            ends += info["_episode"].sum()
            np.testing.assert_array_equal(info["episode"]["l"][info["_episode"]], SMALL["max_steps"])
            # RecordEpisodeStatistics (float64 sums) and gridnav's own stats
            # (float32 sums, as the kernels keep them) agree.
            np.testing.assert_allclose(
                info["episode"]["r"][info["_episode"]],
                info["episode_stats"]["return"][info["_episode_stats"]],
                rtol=1e-5,
                atol=1e-5,
            )
    assert ends == 16 * 2
    sps = benchmark_vector_step(gridnav.GridNavVectorEnv(64, preset="smoke", backend="cpu"), target_duration=0.2)
    assert sps > 0


def test_bad_input_is_refused_and_leaves_the_env_usable():
    e = gridnav.GridNavVectorEnv(3, preset="smoke", env=SMALL, backend="cpu")
    with pytest.raises(ValueError, match=r"step\(\) before reset"):
        e.step(np.zeros(3, dtype=np.int64))
    e.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(3,\), got \(2,\)"):
        e.step(np.zeros(2, dtype=np.int64))
    with pytest.raises(TypeError, match="integers, got an array of dtype float32"):
        e.step(np.zeros(3, dtype=np.float32))
    with pytest.raises(ValueError, match="action 4 of env 2 is out of range"):
        e.step(np.array([0, 1, 4]))
    with pytest.raises(ValueError, match="action -1 of env 0"):
        e.step(np.array([-1, 0, 0]))
    for dtype in (np.int8, np.uint8, np.int16, np.uint16, np.int32, np.uint32, np.int64, np.uint64):
        obs, *_ = e.step(np.array([0, 1, 2], dtype=dtype))
        assert obs.shape == (3, 8)
    with pytest.raises(ValueError, match="unknown config key 'env.widht': did you mean 'env.width'"):
        gridnav.GridNavVectorEnv(2, env={"widht": 8})
    with pytest.raises(ValueError, match="unknown preset"):
        gridnav.GridNavVectorEnv(2, preset="nope")
    with pytest.raises(ValueError, match="no adapter matches 'no-such-adapter'"):
        gridnav.GridNavVectorEnv(2, preset="smoke", adapter="no-such-adapter")
    with pytest.raises(ValueError, match="unknown backend 'cuda'"):
        gridnav.GridNavVectorEnv(2, preset="smoke", backend="cuda")
    with pytest.raises(ValueError, match="autoreset_mode"):
        gridnav.GridNavVectorEnv(2, preset="smoke", autoreset_mode="sometimes")
    with pytest.raises(ValueError, match="env.width"):
        gridnav.GridNavVectorEnv(2, env={"width": 1000})
    with pytest.raises(TypeError, match="num_envs must be an int"):
        gridnav.GridNavVectorEnv("4")


def test_render_and_close(backend):
    e = gridnav.GridNavVectorEnv(3, preset="smoke", backend=backend, render_mode="rgb_array")
    e.reset(seed=0)
    frames = e.render()
    assert isinstance(frames, tuple) and len(frames) == 3
    for f in frames:
        assert f.dtype == np.uint8 and f.ndim == 3 and f.shape[2] == 3
    e.close()
    e.close()
    assert e.closed
    with pytest.raises(ValueError, match="closed"):
        e._core.step(np.zeros(3, dtype=np.uint32))


def test_arrays_are_fresh_and_the_engine_call_releases_the_gil():
    e = gridnav.GridNavVectorEnv(16384, preset="smoke", backend="cpu")
    obs0, _ = e.reset(seed=0)
    obs1, *_ = e.step(np.zeros(16384, dtype=np.int64))
    assert obs1 is not obs0 and not np.shares_memory(obs0, obs1)
    assert obs1.flags.writeable
    # Another Python thread runs while the engine steps: most step calls
    # see it tick. Holding the GIL, a call would see no tick at all (but for
    # a rare thread switch just before it).
    import time

    ticks = []
    stop = threading.Event()

    def count():
        while not stop.is_set():
            ticks.append(time.perf_counter())

    th = threading.Thread(target=count)
    a = np.zeros(16384, dtype=np.int64)
    spans = []
    th.start()
    for _ in range(30):
        t0 = time.perf_counter()
        e.step(a)
        spans.append((t0, time.perf_counter()))
    stop.set()
    th.join()
    ticks = np.array(ticks)
    busy = sum(bool(((ticks > t0) & (ticks < t1)).any()) for t0, t1 in spans)
    assert busy >= len(spans) // 2, f"only {busy} of {len(spans)} steps let another thread run"


def test_bench_runs():
    from gridnav import bench

    out = bench.main(["--num-envs", "64", "--steps", "3", "--minigrid-steps", "1", "--async-envs", "2", "--json"])
    for key in ("raw_env_kernel_sps", "gridnav_vector_env_sps", "minigrid_sync_sps", "minigrid_async_sps"):
        assert out[key] > 0, key
