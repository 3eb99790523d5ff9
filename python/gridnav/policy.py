"""`Policy`: a checkpoint's actor acting on batches of observations on
gridnav's engine (the `act` kernel, or its CPU twin on the CPU backend)."""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from gridnav import _common, _core


class Policy:
    """A trained actor: ``Policy.load(path).act(obs, greedy=False)``."""

    def __init__(self, core: Any):
        self._core = core

    @classmethod
    def load(
        cls,
        path: str | os.PathLike,
        seed: int = 0,
        *,
        backend: str = "auto",
        adapter: str | None = None,
        adapter_index: int | None = None,
    ) -> "Policy":
        """The actor of a checkpoint file or a run directory's newest, on the
        engine ``backend``, ``adapter`` and ``adapter_index`` choose (as the
        envs' do); ``seed`` seeds sampling. A checkpoint that is missing or
        does not load is a :class:`gridnav.CheckpointError`."""
        seed = _common.check_seed(seed)
        index = _common.check_adapter_index(adapter_index)
        _common.before_wgpu(backend)
        return cls(_core.Policy(os.fspath(path), seed, backend=backend, adapter=adapter, adapter_index=index))

    @property
    def obs_dim(self) -> int:
        return self._core.obs_dim

    @property
    def n_actions(self) -> int:
        return self._core.n_actions

    @property
    def engine(self) -> str:
        """The engine it acts on, in one line."""
        return self._core.engine

    def act(self, obs: Any, greedy: bool = False) -> np.ndarray:
        """Actions (int64 ``[B]``) for observations ``[B, obs_dim]`` (or one ``[obs_dim]``)."""
        return self.act_with_logp(obs, greedy)[0]

    def act_with_logp(self, obs: Any, greedy: bool = False) -> tuple[Any, Any]:
        """(actions int64, their log-probabilities float32) for observations
        ``[B, obs_dim]``, each ``[B]`` (or scalars for one ``[obs_dim]``)."""
        return self._act(self._core.act, obs, greedy)

    def act_on_host(self, obs: Any, greedy: bool = False) -> tuple[Any, Any]:
        """`act_with_logp` by the kernel's CPU twin on the host, from the same
        sampling stream: the reference the engine is held to."""
        return self._act(self._core.act_on_host, obs, greedy)

    def _act(self, f: Any, obs: Any, greedy: bool) -> tuple[Any, Any]:
        x = np.asarray(obs, dtype=np.float32)
        one = x.ndim == 1
        if one:
            x = x[None]
        if x.ndim != 2:
            raise ValueError(f"observations must be [B, {self.obs_dim}] or [{self.obs_dim}], got shape {x.shape}")
        actions, logps = f(np.ascontiguousarray(x), bool(greedy))
        actions = actions.astype(np.int64)
        return (actions[0], logps[0]) if one else (actions, logps)
