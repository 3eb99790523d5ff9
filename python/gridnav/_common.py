"""What the vector env, the single env and the SB3 adapter share: opening
the engine's envs, their spaces, and checking actions and seeds."""

from __future__ import annotations

import secrets
import sys
from typing import Any

import numpy as np
from gymnasium import spaces

from gridnav import _core

# The turtlebot's heading features are cos and sin by integer CORDIC in
# 16.16 fixed point, which reaches 65537 / 65536 (exact in float32).
CORDIC_MAX = np.float32(65537 / 65536)


def open_envs(
    num_envs: int,
    preset: str | None,
    config: str | None,
    env: dict[str, Any] | None,
    set: dict[str, Any] | None,
    backend: str,
    adapter: str | None,
    adapter_index: int | None = None,
) -> _core.VecEnv:
    if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)):
        raise TypeError(f"num_envs must be an int, got {type(num_envs).__name__}")
    if not 1 <= num_envs < 2**32:
        raise ValueError(f"num_envs must be at least 1, got {num_envs}")
    if env is not None and not isinstance(env, dict):
        raise TypeError(f"env must be a dict of env settings, got {type(env).__name__}")
    if set is not None and not isinstance(set, dict):
        raise TypeError(f"set must be a dict of 'section.key': value, got {type(set).__name__}")
    sections = {"env": env} if env else None
    before_wgpu(backend)
    return _core.VecEnv(
        int(num_envs),
        preset=preset,
        config=None if config is None else str(config),
        sections=sections,
        set=set,
        backend=backend,
        adapter=adapter,
        adapter_index=check_adapter_index(adapter_index),
    )


def check_adapter_index(index: Any) -> int | None:
    """`index` as an index of :func:`gridnav.adapters`, or None."""
    if index is None:
        return None
    if isinstance(index, bool) or not isinstance(index, (int, np.integer)):
        raise TypeError(f"adapter_index must be an int, got {type(index).__name__}")
    if index < 0:
        raise _core.ConfigError(f"adapter_index must be 0 or more (see gridnav.adapters()), got {index}")
    return int(index)


def before_wgpu(backend: str) -> None:
    """What must load before an engine that may be a wgpu adapter's."""
    if backend != "cpu" and "torch" in sys.modules:
        # torch's Linux wheels load triton (on their first optimizer), whose
        # own LLVM crashes the process when it loads after Mesa's (lavapipe):
        # loaded first, the two live side by side.
        import torch._dynamo  # noqa: F401


def single_spaces(core: _core.VecEnv) -> tuple[spaces.Box, spaces.Discrete]:
    """The observation and action space of one env."""
    od = core.obs_dim
    low = np.zeros(od, dtype=np.float32)
    high = np.ones(od, dtype=np.float32)
    if core.n_actions == 2:
        # turtlebot: target offset (dx/W, dy/H) and the heading's cos and sin.
        low[:4] = -CORDIC_MAX
        high[:4] = CORDIC_MAX
    if core.target_shown is not None:
        # A hidden target's coordinates read -1; the last feature is its
        # shown flag (1 shown, 0 hidden), in [0, 1] as set above.
        at = 0 if core.n_actions == 2 else 2
        low[at : at + 2] = np.minimum(low[at : at + 2], -1.0)
    return (
        spaces.Box(low=low, high=high, shape=(od,), dtype=np.float32),
        spaces.Discrete(core.n_actions),
    )


def check_actions(actions: Any, num_envs: int, n_actions: int) -> np.ndarray:
    """`actions` as a contiguous uint32 array, or TypeError/ValueError naming the problem."""
    a = np.asarray(actions)
    if a.dtype.kind not in "iu":
        raise TypeError(f"actions must be integers, got an array of dtype {a.dtype}")
    if a.shape != (num_envs,):
        raise ValueError(f"actions must have shape ({num_envs},), got {a.shape}")
    # One reduction for unsigned actions, the common case (a sampled MultiDiscrete is int64).
    if a.size and ((a.dtype.kind == "i" and a.min() < 0) or a.max() >= n_actions):
        bad = int(np.flatnonzero((a < 0) | (a >= n_actions))[0])
        raise ValueError(
            f"action {a[bad]} of env {bad} is out of range: the env has {n_actions} actions (0..{n_actions - 1})"
        )
    return np.ascontiguousarray(a, dtype=np.uint32)


def check_seed(seed: Any) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seed must be an int, got {type(seed).__name__}")
    if not 0 <= seed < 2**32:
        raise ValueError(f"seed must be in 0..2**32-1, got {seed}")
    return int(seed)


def vector_seed(seed: Any, num_envs: int) -> int | list[int] | None:
    """Gymnasium's vector seeding: an int `s` (env i gets `s + i`, which is
    gridnav's stream (s, i)) or a list of one seed per env (None entries
    drawn at random). Returns None, the int, or the list of ints."""
    if seed is None:
        return None
    if isinstance(seed, (list, tuple, np.ndarray)):
        seeds = list(seed)
        if len(seeds) != num_envs:
            raise ValueError(
                f"If seeds are passed as a list the length must match num_envs={num_envs} but got length={len(seeds)}."
            )
        if all(s is None for s in seeds):
            return None
        seeds = [random_seed() if s is None else check_seed(s) for s in seeds]
        if all(s == seeds[0] + i for i, s in enumerate(seeds)):
            return seeds[0]
        return seeds
    return check_seed(seed)


def random_seed() -> int:
    return secrets.randbits(32)


def episode_info(num_envs: int, ended: tuple) -> dict[str, Any]:
    """The episodes that ended at a step as Gymnasium's info: `episode_stats`
    with per-key masks, beside its own mask `_episode_stats`."""
    env, ret, length, targets, collisions = ended
    mask = np.zeros(num_envs, dtype=np.bool_)
    mask[env] = True
    stats: dict[str, Any] = {}
    for key, values, dtype in (
        ("return", ret, np.float32),
        ("length", length, np.int64),
        ("targets", targets, np.int64),
        ("collisions", collisions, np.int64),
    ):
        full = np.zeros(num_envs, dtype=dtype)
        full[env] = values
        stats[key] = full
        stats[f"_{key}"] = mask.copy()
    return {"episode_stats": stats, "_episode_stats": mask}
