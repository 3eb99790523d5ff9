"""gridnav's grid-navigation envs stepped by its engine (any GPU through
wgpu, or the CPU backend), as Gymnasium and Stable-Baselines3 vector envs.

- :class:`GridNavVectorEnv`: a ``gymnasium.vector.VectorEnv`` of N envs.
- :class:`GridNavEnv`: one env, a ``gymnasium.Env``.
- ``gridnav.sb3.GridNavVecEnv``: a Stable-Baselines3 ``VecEnv``.
- :class:`Run`, :func:`load_checkpoint`, :class:`Policy`: training runs and
  trained agents; ``gridnav.torch.actor_critic`` builds PyTorch's networks.
- :func:`adapters`: every adapter, numbered as ``adapter_index`` takes them.
- :class:`GridNavError` and its subclasses :class:`ConfigError` (also a
  ``ValueError``), :class:`CheckpointError` (also a ``ValueError``),
  :class:`DeviceError` (also a ``RuntimeError``) and :class:`Interrupted`:
  what gridnav raises, by what the caller does about it.

``gym.make_vec("gridnav/GridNav-v0", num_envs=4096)`` and
``gym.make("gridnav/GridNav-v0")`` work once ``gridnav`` is imported.
"""

import gymnasium as gym

from gridnav._core import (
    CheckpointError,
    ConfigError,
    DeviceError,
    GridNavError,
    Interrupted,
    __version__,
)
from gridnav.env import GridNavEnv
from gridnav.policy import Policy
from gridnav.run import Run, adapter_index_for_local_rank, adapters, load_checkpoint
from gridnav.vector import GridNavVectorEnv

__all__ = [
    "CheckpointError",
    "ConfigError",
    "DeviceError",
    "GridNavEnv",
    "GridNavError",
    "GridNavVectorEnv",
    "Interrupted",
    "Policy",
    "Run",
    "adapter_index_for_local_rank",
    "adapters",
    "load_checkpoint",
    "__version__",
]

ENV_ID = "gridnav/GridNav-v0"

if ENV_ID not in gym.registry:
    gym.register(
        ENV_ID,
        entry_point="gridnav.env:GridNavEnv",
        vector_entry_point="gridnav.vector:GridNavVectorEnv",
    )
