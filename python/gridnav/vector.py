"""`GridNavVectorEnv`: N gridnav envs as one Gymnasium 1.x vector env."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from gridnav import _common


class GridNavVectorEnv(VectorEnv):
    """`num_envs` envs of one config, stepped together by gridnav's engine.

    Args:
        num_envs: how many envs.
        preset: a built-in preset ("default", "paper", "smoke"), as ``--preset``.
        config: a TOML config file, as ``--config``.
        env: settings of the config's ``[env]`` section, e.g. ``{"width": 8, "map": "rooms"}``.
        set: ``{"section.key": value}`` overrides, as ``--set``.
        backend: "auto" (the best GPU, else the CPU backend), "cpu", "vulkan", "metal", "dx12" or "gl".
        adapter: a substring of the adapter's name, as ``--adapter``.
        adapter_index: the adapter at this index of :func:`gridnav.adapters`, as
            ``--adapter-index`` (``backend`` and ``adapter``, when given, must match it).
        seed: the seed of the first ``reset()`` that names none.
        autoreset_mode: an ``AutoresetMode`` (or its value): NEXT_STEP (the default), SAME_STEP or DISABLED.
        render_mode: None or "rgb_array".

    Episodes are truncated at ``env.max_steps``; nothing terminates them
    (reaching a target pays the reward and draws the next one). Observations
    and rewards are float32, ``terminated`` and ``truncated`` bool. When an
    episode ends, ``info["episode_stats"]`` holds its return, length,
    targets and collisions (with Gymnasium's ``_key`` masks).
    """

    metadata = {"render_modes": ["rgb_array"], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int = 1,
        *,
        preset: str | None = None,
        config: str | None = None,
        env: dict[str, Any] | None = None,
        set: dict[str, Any] | None = None,
        backend: str = "auto",
        adapter: str | None = None,
        adapter_index: int | None = None,
        seed: int | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        render_mode: str | None = None,
    ):
        try:
            mode = AutoresetMode(autoreset_mode)
        except ValueError:
            raise ValueError(
                f"unknown autoreset_mode {autoreset_mode!r}: use one of {[m.value for m in AutoresetMode]}"
            ) from None
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"unknown render_mode {render_mode!r}: use None or 'rgb_array'")
        self._seed = None if seed is None else _common.check_seed(seed)
        self._core = _common.open_envs(num_envs, preset, config, env, set, backend, adapter, adapter_index)
        self.num_envs = self._core.num_envs
        self.metadata = {**type(self).metadata, "autoreset_mode": mode}
        self.autoreset_mode = mode
        self.render_mode = render_mode
        self.single_observation_space, self.single_action_space = _common.single_spaces(self._core)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.spec = None
        self.closed = False
        self._started = False
        # Envs whose episode ended at the last step (NEXT_STEP resets them at this one).
        self._ended = np.zeros(self.num_envs, dtype=np.bool_)

    @property
    def engine(self) -> str:
        """The engine the envs run on, in one line."""
        return self._core.engine

    @property
    def config_toml(self) -> str:
        """The whole resolved config, as TOML."""
        return self._core.config_toml

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Starts new episodes: all envs, or those of ``options["reset_mask"]``.

        ``seed`` (an int ``s``, env i's stream (s, i) as Gymnasium's
        ``s + i``, or a list of one seed per env) restarts every env's random
        stream; with none, the first reset uses the
        constructor's seed (or a random one) and later ones go on to each
        env's next episode.
        """
        base = _common.vector_seed(seed, self.num_envs)
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}: only 'reset_mask' is known")
        if mask is not None:
            mask = self._check_mask(mask)
            if base is not None:
                raise ValueError("a seed with a reset_mask: gridnav seeds all envs at once, reset them all to seed")
            if not self._started:
                raise ValueError("reset() with a reset_mask before the first reset()")
            obs = self._core.reset_envs(mask)
            self._ended[mask] = False
            return obs, {}
        if base is None and self._started:
            obs = self._core.reset_envs(np.ones(self.num_envs, dtype=np.bool_))
        elif isinstance(base, list):
            obs = self._core.reset_seeds(np.array(base, dtype=np.uint32))
        else:
            if base is None:
                base = self._seed if self._seed is not None else _common.random_seed()
            obs = self._core.reset(base)
        self._started = True
        self._ended[:] = False
        return obs, {}

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        a = _common.check_actions(actions, self.num_envs, self._core.n_actions)
        if not self._started:
            raise ValueError("step() before reset(): call reset() first")
        mode = self.autoreset_mode
        info: dict[str, Any] = {}
        if mode == AutoresetMode.NEXT_STEP:
            # `_ended` is replaced below, never written in place during a step.
            resetting = self._ended
            any_reset = bool(resetting.any())
            obs, rewards, truncated, ended = self._core.step(a, resetting if any_reset else None)
            if any_reset:
                # These envs started a new episode instead of stepping.
                rewards[resetting] = 0.0
                truncated[resetting] = False
                keep = ~resetting[ended[0]]
                ended = tuple(x[keep] for x in ended)
        elif mode == AutoresetMode.DISABLED:
            if self._ended.any():
                envs = np.flatnonzero(self._ended)[:8].tolist()
                raise ValueError(
                    f"envs {envs} ended and were not reset: with autoreset_mode DISABLED call "
                    "reset(options={'reset_mask': mask}) first"
                )
            obs, rewards, truncated, ended = self._core.step(a)
        else:
            obs, rewards, truncated, ended = self._core.step(a)
            if truncated.any():
                final_obs = np.full(self.num_envs, None, dtype=object)
                for i in np.flatnonzero(truncated):
                    final_obs[i] = obs[i]
                info["final_obs"] = final_obs
                info["_final_obs"] = truncated.copy()
                info["final_info"] = _common.episode_info(self.num_envs, ended)
                info["_final_info"] = truncated.copy()
                obs = self._core.reset_envs(truncated)
        if mode != AutoresetMode.SAME_STEP and len(ended[0]):
            info.update(_common.episode_info(self.num_envs, ended))
        if mode != AutoresetMode.SAME_STEP:
            self._ended = truncated.copy()
        terminated = np.zeros(self.num_envs, dtype=np.bool_)
        return obs, rewards, terminated, truncated, info

    def render(self) -> tuple[np.ndarray, ...] | None:
        """With render_mode "rgb_array", each env's current map, target and
        robot as a uint8 HxWx3 frame (gridnav's renderer)."""
        if self.render_mode is None:
            return None
        if not self._started:
            raise ValueError("render() before reset(): call reset() first")
        return tuple(self._core.render(list(range(self.num_envs)), 16))

    def close_extras(self, **kwargs: Any) -> None:
        self._core.close()

    def _check_mask(self, mask: Any) -> np.ndarray:
        if not isinstance(mask, np.ndarray):
            raise TypeError(f"`options['reset_mask']` must be a numpy array, got {type(mask)}")
        if mask.shape != (self.num_envs,):
            raise ValueError(
                f"`options['reset_mask']` must have shape `({self.num_envs},)`, got {mask.shape}"
            )
        if mask.dtype != np.bool_:
            raise TypeError(f"`options['reset_mask']` must have `dtype=np.bool_`, got {mask.dtype}")
        if not mask.any():
            raise ValueError("`options['reset_mask']` must contain at least one True value")
        return np.ascontiguousarray(mask)
