"""env.target_shown = k: one more feature, the target hidden (-1) k steps
after each draw, everything else as with the target always shown."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import gridnav
from conftest import SMALL


def run(env, actions, seed):
    obs, _ = env.reset(seed=seed)
    out, rewards = [obs], []
    for a in actions:
        obs, r, *_ = env.step(a)
        out.append(obs)
        rewards.append(r)
    return np.array(out), np.array(rewards)


@pytest.mark.parametrize("dynamics", ["grid", "turtlebot"])
def test_the_flag_is_last_and_a_hidden_target_reads_minus_one(dynamics):
    n, t, k = 6, 40, 2
    base = {**SMALL, "dynamics": dynamics, "goal_radius": 1.5}
    shown = gridnav.GridNavVectorEnv(n, preset="smoke", env={**base, "target_shown": k}, backend="cpu")
    always = gridnav.GridNavVectorEnv(n, preset="smoke", env=base, backend="cpu")
    od = always.single_observation_space.shape[0]
    space = shown.single_observation_space
    assert space.shape == (od + 1,)
    at = 2 if dynamics == "grid" else 0
    assert (space.low[at : at + 2] <= -1).all()
    assert (space.low[-1], space.high[-1]) == (0, 1)
    assert shown.observation_space == gym.vector.utils.batch_space(space, n)

    n_actions = shown.single_action_space.n
    actions = np.random.default_rng(1).integers(0, n_actions, size=(t, n))
    obs, rewards = run(shown, actions, seed=7)
    want_obs, want_rewards = run(always, actions, seed=7)
    np.testing.assert_array_equal(rewards, want_rewards)
    assert all(space.contains(o) for o in obs.reshape(-1, od + 1))
    flag = obs[..., -1]
    assert set(np.unique(flag)) == {0.0, 1.0}
    # The first observation of every episode shows its target.
    assert (flag[0] == 1).all()
    visible = flag == 1
    np.testing.assert_array_equal(obs[visible][:, :-1], want_obs[visible])
    hidden = obs[~visible]
    assert (hidden[:, at : at + 2] == -1).all()
    keep = [i for i in range(od) if i not in (at, at + 1)]
    np.testing.assert_array_equal(hidden[:, keep], want_obs[~visible][:, keep])


@pytest.mark.parametrize("dynamics", ["grid", "turtlebot"])
def test_the_single_env_passes_gymnasiums_checker(dynamics):
    e = gridnav.GridNavEnv(preset="smoke", env={"dynamics": dynamics, "target_shown": 1}, backend="cpu")
    assert e.observation_space.shape == (4 + 8 + 1,)
    check_env(e)
