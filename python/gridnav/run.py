"""Training runs and their checkpoints from Python, over the library's run
(`gridnav::run::Run`, what `gridnav train` runs)."""

from __future__ import annotations

import json
import os
from typing import Any, Iterator

from gridnav import _common, _core


class Run:
    """A training run writing its run directory, as ``gridnav train`` does.

    Iterating it runs one update per item and yields that update's metrics
    (a dict of the fixed names: ``update``, ``env_steps``, ``sps``,
    ``episodes``, ``mean_return``, ...); after the last update the run is
    finished and ``summary()`` holds ``summary.json``'s content.

    Args:
        preset: a built-in preset, as ``--preset``.
        config: a TOML config file, as ``--config``.
        set: ``{"section.key": value}`` overrides, as ``--set``.
        out: the run directory (default ``runs/<name>-<timestamp>``).
        backend, adapter: as the CLI's ``--backend`` and ``--adapter``.
        adapter_index: the adapter at this index of :func:`gridnav.adapters`, as
            ``--adapter-index`` (e.g. the GPU a cluster scheduler assigned, see
            :func:`adapter_index_for_local_rank`); ``backend`` and ``adapter``,
            when given too, must match it.

    Errors are :class:`gridnav.GridNavError`\ s: a bad config key or value is a
    :class:`gridnav.ConfigError` (a ``ValueError``), and so is an adapter
    index out of range; a backend with no adapter here is a
    :class:`gridnav.DeviceError` (see docs/python.md).
    """

    def __init__(
        self,
        preset: str | None = None,
        config: str | os.PathLike | None = None,
        set: dict[str, Any] | None = None,
        out: str | os.PathLike | None = None,
        backend: str = "auto",
        adapter: str | None = None,
        adapter_index: int | None = None,
        *,
        _core_run: Any = None,
    ):
        if _core_run is not None:
            self._run = _core_run
            return
        if set is not None and not isinstance(set, dict):
            raise TypeError(f"set must be a dict of 'section.key': value, got {type(set).__name__}")
        _common.before_wgpu(backend)
        self._run = _core.Run(
            preset=preset,
            config=None if config is None else os.fspath(config),
            set=set,
            out=None if out is None else os.fspath(out),
            backend=backend,
            adapter=adapter,
            adapter_index=_common.check_adapter_index(adapter_index),
        )

    @classmethod
    def resume(
        cls,
        path: str | os.PathLike,
        out: str | os.PathLike | None = None,
        updates: int | None = None,
        backend: str = "auto",
        adapter: str | None = None,
        set: dict[str, Any] | None = None,
        adapter_index: int | None = None,
    ) -> "Run":
        """Goes on from a run directory or checkpoint file, as ``gridnav train --resume``.

        ``set`` gives new values to keys of :attr:`RESUME_CHANGEABLE` (learning
        settings the checkpoint's state does not depend on: ``train.lr``,
        ``train.ent_coef``, ``train.clip_coef``, ...); any other key is a
        :class:`gridnav.ConfigError` (a ValueError), since the checkpoint's
        config is the run's. A ``path`` with no checkpoint that loads is a
        :class:`gridnav.CheckpointError`.
        """
        if set is not None and not isinstance(set, dict):
            raise TypeError(f"set must be a dict of 'section.key': value, got {type(set).__name__}")
        _common.before_wgpu(backend)
        core = _core.Run.resume(
            os.fspath(path),
            None if out is None else os.fspath(out),
            updates,
            backend,
            adapter,
            set,
            _common.check_adapter_index(adapter_index),
        )
        return cls(_core_run=core)

    #: The keys ``Run.resume(set=...)`` may change.
    RESUME_CHANGEABLE: tuple[str, ...] = tuple(_core.Run.RESUME_CHANGEABLE)

    @property
    def dir(self) -> str:
        return str(self._run.dir)

    @property
    def config(self) -> dict[str, Any]:
        """The resolved config."""
        return json.loads(self._run.config_json)

    @property
    def start_line(self) -> str:
        return self._run.start_line

    def __iter__(self) -> Iterator[dict[str, Any]]:
        return self

    def __next__(self) -> dict[str, Any]:
        return json.loads(self._run.step_json())

    def checkpoint(self) -> str:
        """Writes a checkpoint of the run now and returns its file (a
        population: a glob over its agents' files, one per agent). It holds
        the same as the ones written on ``run.checkpoint_every``: a resume
        from it goes on bit for bit. ValueError before the first update."""
        return self._run.checkpoint()

    def last_checkpoint(self) -> str | None:
        """The newest checkpoint written (on the cadence, by :meth:`checkpoint`
        or at the end), without writing one; None before the first."""
        return self._run.last_checkpoint()

    def finish(self) -> dict[str, Any]:
        """Ends the run now (``interrupted`` unless every update ran) and returns its summary."""
        return json.loads(self._run.finish())

    def summary(self) -> dict[str, Any]:
        """``summary.json`` of a run that ended (ValueError while it goes on)."""
        return json.loads(self._run.summary_json())


def adapters(backend: str | None = None) -> list[dict[str, Any]]:
    """Every adapter wgpu sees, numbered as ``adapter_index`` (and the CLI's
    ``--adapter-index``) takes them: what ``gridnav adapters --json`` prints,
    one dict per adapter, ``{"index", "name", "backend", "type",
    "pci_bus_id", "driver"}``.

    The order is stable on one machine: adapters whose driver gives a PCI bus
    id first, by bus id (the order of ``nvidia-smi`` and NVML, and CUDA's
    under ``CUDA_DEVICE_ORDER=PCI_BUS_ID``), then by backend (vulkan, metal,
    dx12, gl), then by name. ``backend`` keeps only that backend's entries
    (their indices unchanged)."""
    _common.before_wgpu("auto")
    listed = json.loads(_core.adapters_json())
    if backend is None:
        return listed
    return [a for a in listed if a["backend"] == backend.lower()]


def adapter_index_for_local_rank(rank: int, backend: str = "auto", adapter: str | None = None) -> int | None:
    """The index of :func:`adapters` that a process of local rank ``rank``
    on its node takes, as an MPI rank of ``gridnav train`` does: the
    ``rank``-th adapter of the best one's kind (device type and backend,
    among those ``backend`` and ``adapter`` admit), counted in the order of
    :func:`adapters`, wrapping round past the last. None where there is no
    adapter (the CPU backend). :mod:`gridnav.tune` maps a trial's Ray GPU id
    through it."""
    if isinstance(rank, bool) or not isinstance(rank, int) or rank < 0:
        raise _core.ConfigError(f"a local rank is an int of 0 or more, got {rank!r}")
    _common.before_wgpu(backend)
    return _core.adapter_index_for_local_rank(rank, backend, adapter)


def resolve_config(
    preset: str | None = None,
    config: str | os.PathLike | None = None,
    set: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The config ``Run(preset, config, set)`` would run, resolved and
    checked (:class:`gridnav.ConfigError`, a ValueError, naming a bad key or
    value), without starting anything."""
    if set is not None and not isinstance(set, dict):
        raise TypeError(f"set must be a dict of 'section.key': value, got {type(set).__name__}")
    text = _core.Run.resolve_config_json(preset, None if config is None else os.fspath(config), set)
    return json.loads(text)


def load_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """A checkpoint file, or a run directory's newest checkpoint, as
    ``{"tensors": {name: float32 array}, "config": dict, "update": int, ...}``;
    tensors are named and shaped as PyTorch's ``nn.Sequential``
    (``actor.0.weight`` ``[out, in]``, ...). A file that is missing or not a
    gridnav checkpoint is a :class:`gridnav.CheckpointError`."""
    tensors, config, meta = _core.load_checkpoint(os.fspath(path))
    return {"tensors": tensors, "config": json.loads(config), **meta}
