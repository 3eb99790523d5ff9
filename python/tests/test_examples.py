"""The examples in examples/python run, and the CleanRL-style PPO learns."""

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

EXAMPLES = Path(__file__).resolve().parents[2] / "examples" / "python"


def example(name):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("backend", ["cpu", "vulkan"])
def test_cleanrl_ppo_learns(backend):
    """Mean return from about 8 (the first quarter of the episodes) to
    about 60 (the last) in 32k steps; seeded, the same bits on both backends."""
    ppo = example("cleanrl_ppo")
    episodes = ppo.train(ppo.Args(backend=backend, total_timesteps=32_768))
    r = np.array([ret for _, ret in episodes])
    k = len(r) // 4
    assert len(r) >= 400
    first, last = r[:k].mean(), r[-k:].mean()
    assert last > first + 25, f"mean return {first:.1f} in the first quarter of the episodes, {last:.1f} in the last"


def test_sb3_example_runs():
    model = example("sb3_ppo").main(num_envs=8, total_timesteps=1024, backend="cpu", seed=0)
    assert model.num_timesteps >= 1024


def test_run_plot_example_draws_the_curve(tmp_path):
    path = example("run_plot").main("smoke", str(tmp_path / "run"), "cpu", None)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / "run" / "summary.json").is_file()
