"""The three autoreset modes against hand-worked trajectories, in the
manner of Gymnasium's tests/vector/test_autoreset_mode.py.

The env: an open 4x4 grid with no rays, so an observation is
(x, y, tx, ty) / 3 and the hand-worked model below knows every move:
action 0 up, 1 down, 2 left, 3 right; a move off the grid stays put and
costs the collision penalty; each step pays progress toward the target
minus the step cost (and the goal reward when reached, after which a new
target is drawn, so the model takes the target from the observation).
Episodes last 3 steps.
"""

import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import gridnav

ENV = {"width": 4, "height": 4, "map": "open", "rays": 0, "max_steps": 3}
MOVES = {0: (0, 1), 1: (0, -1), 2: (-1, 0), 3: (1, 0)}


def cell(obs_row):
    return tuple(int(round(v * 3)) for v in obs_row[:2])


def model_step(obs_row, action):
    """The position and reward one step gives (target reached: reward only)."""
    (x, y), (tx, ty) = cell(obs_row), tuple(int(round(v * 3)) for v in obs_row[2:4])
    dx, dy = MOVES[action]
    nx, ny = x + dx, y + dy
    moved = 0 <= nx < 4 and 0 <= ny < 4
    if not moved:
        nx, ny = x, y
    d0 = np.float32(np.sqrt(np.float32((x - tx) ** 2 + (y - ty) ** 2)))
    d1 = np.float32(np.sqrt(np.float32((nx - tx) ** 2 + (ny - ty) ** 2)))
    r = np.float32(d0 - d1) - np.float32(0.01)
    r -= np.float32(0.0 if moved else 0.1)
    r += np.float32(10.0 if (nx, ny) == (tx, ty) else 0.0)
    return (nx, ny), np.float32(r)


# Up, up, right for env 0; left (a collision), right, up for env 1, then again.
ACTIONS = [np.array([0, 2]), np.array([0, 3]), np.array([3, 0])]


def make(mode):
    e = gridnav.GridNavVectorEnv(2, preset="smoke", env=ENV, backend="cpu", autoreset_mode=mode)
    assert e.metadata["autoreset_mode"] == AutoresetMode(mode)
    return e


def run_episode(e, obs):
    """Three steps checked against the model; returns the last step and the model's returns."""
    returns = np.zeros(2, dtype=np.float32)
    for t, a in enumerate(ACTIONS):
        want = [model_step(obs[i], a[i]) for i in range(2)]
        obs, rew, term, trunc, info = e.step(a)
        assert rew.dtype == np.float32 and obs.dtype == np.float32
        assert term.dtype == np.bool_ and trunc.dtype == np.bool_
        np.testing.assert_array_equal(rew, [w[1] for w in want])
        returns += rew
        assert not term.any()
        np.testing.assert_array_equal(trunc, [t == 2] * 2)
        if e.autoreset_mode != AutoresetMode.SAME_STEP or t < 2:
            assert [cell(o) for o in obs] == [w[0] for w in want]
        if t < 2:
            assert info == {}
    return obs, rew, trunc, info, returns, want


def check_stats(stats, returns):
    np.testing.assert_array_equal(stats["_return"], [True, True])
    np.testing.assert_array_equal(stats["return"], returns)
    np.testing.assert_array_equal(stats["length"], [3, 3])


def test_next_step():
    e = make(AutoresetMode.NEXT_STEP)
    obs, _ = e.reset(seed=11)
    assert [cell(o) for o in obs] == [(0, 0), (0, 0)]
    obs, rew, trunc, info, returns, want = run_episode(e, obs)
    # The final observation is returned; the episode stats come with it.
    assert [cell(o) for o in obs] == [w[0] for w in want]
    np.testing.assert_array_equal(info["_episode_stats"], [True, True])
    check_stats(info["episode_stats"], returns)
    # The next step resets: its actions are ignored, reward 0, nothing done.
    obs, rew, term, trunc, info = e.step(np.array([3, 3]))
    assert [cell(o) for o in obs] == [(0, 0), (0, 0)]
    np.testing.assert_array_equal(rew, [0, 0])
    assert not term.any() and not trunc.any() and info == {}
    run_episode(e, obs)


def test_same_step():
    e = make(AutoresetMode.SAME_STEP)
    obs, _ = e.reset(seed=11)
    obs, rew, trunc, info, returns, want = run_episode(e, obs)
    # Reset within the step: the new episode's first observation...
    assert [cell(o) for o in obs] == [(0, 0), (0, 0)]
    # ...and the old one's last in final_obs, its stats in final_info.
    np.testing.assert_array_equal(info["_final_obs"], [True, True])
    assert info["final_obs"].dtype == object
    assert [cell(o) for o in info["final_obs"]] == [w[0] for w in want]
    np.testing.assert_array_equal(info["_final_info"], [True, True])
    check_stats(info["final_info"]["episode_stats"], returns)
    assert "episode_stats" not in info
    run_episode(e, obs)


def test_disabled():
    e = make(AutoresetMode.DISABLED)
    obs, _ = e.reset(seed=11)
    obs, rew, trunc, info, returns, want = run_episode(e, obs)
    assert [cell(o) for o in obs] == [w[0] for w in want]
    check_stats(info["episode_stats"], returns)
    with pytest.raises(ValueError, match=r"envs \[0, 1\] ended and were not reset"):
        e.step(np.array([0, 0]))
    obs, info = e.reset(options={"reset_mask": np.array([True, False])})
    assert cell(obs[0]) == (0, 0) and cell(obs[1]) == want[1][0]
    with pytest.raises(ValueError, match=r"envs \[1\] ended"):
        e.step(np.array([0, 0]))
    obs, _ = e.reset(options={"reset_mask": np.array([False, True])})
    assert [cell(o) for o in obs] == [(0, 0), (0, 0)]
    run_episode(e, obs)


def test_reset_mask_is_checked():
    e = make(AutoresetMode.DISABLED)
    e.reset(seed=1)
    with pytest.raises(TypeError, match="numpy array"):
        e.reset(options={"reset_mask": [True, False]})
    with pytest.raises(ValueError, match="shape"):
        e.reset(options={"reset_mask": np.array([True])})
    with pytest.raises(TypeError, match="dtype"):
        e.reset(options={"reset_mask": np.array([1, 0])})
    with pytest.raises(ValueError, match="at least one True"):
        e.reset(options={"reset_mask": np.array([False, False])})
    e.step(np.array([0, 0]))
