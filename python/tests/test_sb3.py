import numpy as np
import pytest
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecMonitor

from gridnav.sb3 import GridNavVecEnv
from conftest import SMALL


def test_vec_env_api():
    e = GridNavVecEnv(4, preset="smoke", env=SMALL, backend="cpu")
    assert e.seed(10) == [10, 11, 12, 13]
    obs = e.reset()
    assert obs.shape == (4, 8) and obs.dtype == np.float32
    again = GridNavVecEnv(4, preset="smoke", env=SMALL, backend="cpu")
    again.seed(10)
    np.testing.assert_array_equal(again.reset(), obs)
    assert e.get_attr("render_mode") == [None] * 4
    assert e.get_attr("num_envs", [1, 2]) == [4, 4]
    assert e.env_method("render", indices=[0, 1]) == [None, None]
    assert e.env_is_wrapped(VecMonitor) == [False] * 4
    for t in range(SMALL["max_steps"]):
        obs, rew, dones, infos = e.step(np.array([0, 1, 2, 3]))
        assert rew.dtype == np.float32 and dones.dtype == np.bool_
        assert dones.all() == (t == SMALL["max_steps"] - 1)
    for info in infos:
        assert info["TimeLimit.truncated"] is True
        assert info["terminal_observation"].shape == (8,)
        assert info["episode_stats"]["length"] == SMALL["max_steps"]
    # The robots are back at the start cell of their new episode.
    np.testing.assert_array_equal(obs[:, :2], 0)
    assert not np.array_equal(np.stack([i["terminal_observation"] for i in infos])[:, :2], obs[:, :2])
    with pytest.raises(ValueError, match="SAME_STEP"):
        GridNavVecEnv(2, preset="smoke", autoreset_mode="NextStep")
    e.close()
    e.close()


class Returns(BaseCallback):
    def __init__(self):
        super().__init__()
        self.returns = []

    def _on_step(self):
        self.returns += [i["episode"]["r"] for i in self.locals["infos"] if "episode" in i]
        return True


@pytest.mark.parametrize("backend", ["cpu", "vulkan"])
def test_sb3_ppo_learns(backend):
    """PPO raises the mean episode return from about 7 (its untrained first
    episodes) to about 50 in 20k steps (seeded; the envs give the same bits
    on both backends, so both runs are the same run)."""
    torch.manual_seed(0)
    torch.set_num_threads(1)
    env = VecMonitor(
        GridNavVecEnv(16, preset="smoke", env={"max_steps": 64, "rays": 4}, backend=backend, seed=0)
    )
    cb = Returns()
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=256, n_epochs=4, learning_rate=3e-3, seed=0, device="cpu")
    model.learn(total_timesteps=20_000, callback=cb)
    r = np.array(cb.returns)
    k = len(r) // 5
    assert len(r) >= 300
    first, last = r[:k].mean(), r[-k:].mean()
    assert last > first + 25, f"mean return {first:.1f} in the first fifth of the episodes, {last:.1f} in the last"
