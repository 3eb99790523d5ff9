import pytest
from gymnasium.utils.env_checker import check_env

import gridnav


@pytest.mark.parametrize(
    "env",
    [
        {},
        {"dynamics": "turtlebot", "map": "rooms", "rays": 3},
        {"map": "maze", "rays": 0, "max_steps": 5},
    ],
)
def test_check_env_passes(env):
    check_env(gridnav.GridNavEnv(preset="smoke", env=env, backend="cpu"))


def test_check_env_passes_with_rendering_on_the_adapter():
    e = gridnav.GridNavEnv(preset="smoke", backend="vulkan", render_mode="rgb_array")
    check_env(e)
    e.reset(seed=3)
    frame = e.render()
    assert frame.dtype.name == "uint8" and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.shape[0] > 50 and frame.shape[1] > 50
    # More than a blank page: map, robot and target colours.
    assert len({tuple(p) for p in frame.reshape(-1, 3)[::7]}) > 4


def test_single_env_episode_ends_truncated_with_its_stats():
    e = gridnav.GridNavEnv(preset="smoke", env={"max_steps": 5}, backend="cpu")
    e.reset(seed=1)
    total = 0.0
    for i in range(5):
        obs, r, term, trunc, info = e.step(i % 4)
        total += r
        assert term is False and trunc == (i == 4)
    assert info["episode_stats"]["length"] == 5
    assert info["episode_stats"]["return"] == pytest.approx(total, abs=1e-5)
    with pytest.raises(ValueError, match="call reset"):
        e.step(0)
    e.reset()
    e.step(0)
