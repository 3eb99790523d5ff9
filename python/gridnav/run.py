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
        adapter_index: the adapter at this index of :func:`adapters` (for
            ``backend``), e.g. the GPU a cluster scheduler assigned; ``adapter``,
            when given too, must match its name.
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
            adapter_index=adapter_index,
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
        ValueError, since the checkpoint's config is the run's.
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
            adapter_index,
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


def adapters(backend: str = "auto") -> list[dict[str, Any]]:
    """The adapters ``adapter_index`` numbers for ``backend``, in that order:
    ``[{"index", "name", "backend", "device_type", "pci_bus_id"}]``.

    Hardware adapters come first, ordered by PCI bus id where the driver
    reports one (the order of ``nvidia-smi`` and NVML, and CUDA's under
    ``CUDA_DEVICE_ORDER=PCI_BUS_ID``), else in the driver's order; software
    rasterizers (lavapipe) come after them. ``auto`` numbers the adapters of
    the best adapter's backend, so one GPU is not counted once per API."""
    return _core.Run.adapters(backend)


def resolve_config(
    preset: str | None = None,
    config: str | os.PathLike | None = None,
    set: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The config ``Run(preset, config, set)`` would run, resolved and
    checked (ValueError naming a bad key or value), without starting anything."""
    if set is not None and not isinstance(set, dict):
        raise TypeError(f"set must be a dict of 'section.key': value, got {type(set).__name__}")
    text = _core.Run.resolve_config_json(preset, None if config is None else os.fspath(config), set)
    return json.loads(text)


def load_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """A checkpoint file, or a run directory's newest checkpoint, as
    ``{"tensors": {name: float32 array}, "config": dict, "update": int, ...}``;
    tensors are named and shaped as PyTorch's ``nn.Sequential``
    (``actor.0.weight`` ``[out, in]``, ...)."""
    tensors, config, meta = _core.load_checkpoint(os.fspath(path))
    return {"tensors": tensors, "config": json.loads(config), **meta}
