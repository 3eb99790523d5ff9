"""`GridNavEnv`: one gridnav env as a Gymnasium env, on the same engine."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from gridnav import _common


class GridNavEnv(gym.Env):
    """One env of the config (see :class:`gridnav.GridNavVectorEnv` for the
    arguments). An episode lasts ``env.max_steps`` steps and ends truncated;
    its last step's info holds ``episode_stats`` (return, length, targets,
    collisions)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        *,
        preset: str | None = None,
        config: str | None = None,
        env: dict[str, Any] | None = None,
        set: dict[str, Any] | None = None,
        backend: str = "auto",
        adapter: str | None = None,
        adapter_index: int | None = None,
        render_mode: str | None = None,
    ):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"unknown render_mode {render_mode!r}: use None or 'rgb_array'")
        self._core = _common.open_envs(1, preset, config, env, set, backend, adapter, adapter_index)
        self.observation_space, self.action_space = _common.single_spaces(self._core)
        self.render_mode = render_mode
        self._started = False
        self._ended = False

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}: GridNavEnv takes none")
        if seed is not None:
            seed = _common.check_seed(seed)
        super().reset(seed=seed)
        if seed is None and self._started:
            obs = self._core.reset_envs(np.ones(1, dtype=np.bool_))
        else:
            # A seed of its own, or one drawn from the env's np_random.
            base = seed if seed is not None else int(self.np_random.integers(2**32))
            obs = self._core.reset(base)
        self._started = True
        self._ended = False
        return obs[0], {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a = np.asarray(action)
        if a.shape not in ((), (1,)):
            raise ValueError(f"action must be one int, got shape {a.shape}")
        a = _common.check_actions(a.reshape(1), 1, self._core.n_actions)
        if not self._started:
            raise ValueError("step() before reset(): call reset() first")
        if self._ended:
            raise ValueError("the episode ended (truncated): call reset() first")
        obs, rewards, truncated, ended = self._core.step(a)
        info: dict[str, Any] = {}
        if len(ended[0]):
            _, ret, length, targets, collisions = ended
            info["episode_stats"] = {
                "return": float(ret[0]),
                "length": int(length[0]),
                "targets": int(targets[0]),
                "collisions": int(collisions[0]),
            }
        self._ended = bool(truncated[0])
        return obs[0], float(rewards[0]), False, self._ended, info

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            return None
        if not self._started:
            raise ValueError("render() before reset(): call reset() first")
        return self._core.render([0], 16)[0]

    def close(self) -> None:
        self._core.close()
