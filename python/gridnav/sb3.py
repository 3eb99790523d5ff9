"""`GridNavVecEnv`: gridnav's envs as a Stable-Baselines3 ``VecEnv``.

SB3 2.x takes its own vector envs, not Gymnasium's, so this adapter wraps a
:class:`gridnav.GridNavVectorEnv` in SAME_STEP mode: an env whose episode
ends is reset within the step, and its info holds
``terminal_observation`` (the episode's last observation),
``TimeLimit.truncated`` and gridnav's ``episode_stats``. Wrap it in SB3's
``VecMonitor`` for SB3's own episode statistics.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices

from gridnav.vector import GridNavVectorEnv


class GridNavVecEnv(VecEnv):
    """`num_envs` envs; the keyword arguments are :class:`gridnav.GridNavVectorEnv`'s
    (but ``autoreset_mode``, which is SAME_STEP)."""

    def __init__(self, num_envs: int, **kwargs: Any):
        if "autoreset_mode" in kwargs:
            raise ValueError("GridNavVecEnv steps in SAME_STEP mode, as SB3 does: do not pass autoreset_mode")
        self.venv = GridNavVectorEnv(num_envs, autoreset_mode=AutoresetMode.SAME_STEP, **kwargs)
        super().__init__(num_envs, self.venv.single_observation_space, self.venv.single_action_space)
        self._actions: np.ndarray | None = None

    def reset(self) -> np.ndarray:
        # SB3's seed(s) gives env i the seed s + i, Gymnasium's int seed s.
        seed = self._seeds[0]
        obs, _ = self.venv.reset(seed=seed)
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self):
        if self._actions is None:
            raise ValueError("step_wait() without step_async(actions)")
        actions, self._actions = self._actions, None
        obs, rewards, terminated, truncated, info = self.venv.step(actions)
        dones = terminated | truncated
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if dones.any():
            stats = info["final_info"]["episode_stats"]
            for i in np.flatnonzero(dones):
                infos[i] = {
                    "terminal_observation": info["final_obs"][i],
                    "TimeLimit.truncated": bool(truncated[i] and not terminated[i]),
                    "episode_stats": {
                        "return": float(stats["return"][i]),
                        "length": int(stats["length"][i]),
                        "targets": int(stats["targets"][i]),
                        "collisions": int(stats["collisions"][i]),
                    },
                }
        return obs, rewards, dones, infos

    def close(self) -> None:
        self.venv.close()

    def get_images(self) -> Sequence[np.ndarray | None]:
        frames = self.venv.render()
        return [None] * self.num_envs if frames is None else list(frames)

    def _indices(self, indices: VecEnvIndices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, int):
            return [indices]
        return list(indices)

    # All envs share one config and one engine: an attribute or method is
    # the vector env's, the same for every index.
    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        value = getattr(self.venv, attr_name)
        return [value for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        if len(self._indices(indices)) != self.num_envs:
            raise ValueError("gridnav's envs share their attributes: set them for all envs at once")
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        result = getattr(self.venv, method_name)(*method_args, **method_kwargs)
        return [result for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._indices(indices)]
