"""gridnav runs as Ray Tune trials: sweeps, searches and Population Based
Training over many machines, one :class:`gridnav.Run` per trial.

``gridnav.tune`` needs ``ray[tune]`` (it is not imported by ``import gridnav``)::

    from ray import tune
    import gridnav.tune

    tuner = tune.Tuner(
        tune.with_resources(gridnav.tune.trainable, gridnav.tune.trial_resources()),
        param_space={"preset": "smoke", "train.lr": tune.loguniform(1e-3, 3e-2)},
        tune_config=tune.TuneConfig(metric="mean_return", mode="max", num_samples=8),
    )
    results = tuner.fit()

The trial's config
------------------
Keys with a dot are gridnav config keys, the names of the TOML file and of
``Run(set=...)`` (``"train.lr"``, ``"env.width"``, ``"population.agents"``);
a section may also be a nested dict (``{"train": {"lr": ...}}``). Ray's search
spaces (``tune.grid_search``, ``tune.loguniform``, ...) work on any of them.
Keys without a dot are the trainable's own (:data:`OPTIONS`): ``preset``,
``config_file`` (an absolute path: a trial runs in its own working
directory), ``backend``, ``adapter``, ``adapter_index``, ``checkpoint_every``
and two keys of fault injection for tests. Any other key is a ValueError
naming it.

One trial is one agent, or one population of ``population.agents`` agents
(with ``population.sweep``), trained in the same dispatches; the reported
metrics are then the population's means, as ``gridnav train`` prints them.

What a trial reports
--------------------
Every update, ``tune.report`` gets the fixed metric names (``update``,
``env_steps``, ``sps``, ``episodes``, ``mean_return``, ...; a name whose value
is None, e.g. ``mean_return`` before any episode ended, is NaN, which PBT
skips), plus ``restores`` (times this trial started from a checkpoint) and
``exploits`` (how many of those were another trial's, i.e. PBT's exploit).
Give ``PopulationBasedTraining`` ``time_attr="update"``, not Ray's
``training_iteration``: ``update`` is the lineage's own count, carried in the
checkpoint, where after an exploit of a trial that was still running Ray can
pair the donor's checkpoint with an earlier result's iteration, so that a
trial meets a perturbation on its last update and ends on an earlier
checkpoint (``examples/python/pbt_vs_grid.py``).
Every ``checkpoint_every`` updates (default 1) and at the last one, the report
carries a checkpoint: a directory laid out as a gridnav run directory
(``config.toml``, ``checkpoints/update-N.safetensors`` or a population's
``agents/agent-K/checkpoints/...``, the metrics so far), so ``gridnav train
--resume DIR --out NEW`` and :func:`gridnav.load_checkpoint` read it too.

A trial with a checkpoint (``tune.get_checkpoint()``: Tune's restart after a
failure, or PBT's exploit) resumes it: bit for bit the run it was, on the
same engine. The trial's config may differ from the checkpoint's in
``train.updates`` and in :data:`gridnav.Run.RESUME_CHANGEABLE` (``train.lr``,
``train.ent_coef``, ``train.clip_coef``, ``train.vf_coef``,
``train.max_grad_norm``): PBT's explore step changes those, and the run goes
on from the other trial's parameters, Adam moments and env states with this
trial's values. Any other difference is a ValueError naming the keys.

Each start of a trial writes its own run directory, ``gridnav/run-NNN`` (the
first ``run-000``) in the trial's working directory, which Ray makes on the
node that runs it and copies to the trial's storage directory (``Result.path``)
under ``tune.RunConfig(sync_config=tune.SyncConfig(sync_artifacts=True))``; one that resumed a
checkpoint carries its metrics so far and names the trial and update it came
from in ``restored-from.json``. Unless the trial's config sets
``run.tensorboard``, it is off: Tune logs the reported metrics itself.

Where a trial runs
------------------
With ``backend`` left out, a trial that Ray gave a GPU (``ray.get_gpu_ids()``,
see :func:`trial_resources`) runs on that GPU's wgpu adapter, chosen by
index, and a trial without one runs on the CPU backend. Vulkan does not read
``CUDA_VISIBLE_DEVICES`` (which Ray sets), so the index has to be explicit:
Ray's GPU id ``i`` is the ``i``-th GPU of the node as CUDA numbers them, and
gridnav maps it as it maps an MPI rank's local rank,
:func:`gridnav.adapter_index_for_local_rank`: the ``i``-th adapter of the best
kind (discrete Vulkan GPUs, say) in the order of :func:`gridnav.adapters`,
which puts adapters with a PCI bus id first, by bus id. The two agree where
CUDA numbers by bus too: start the nodes with ``CUDA_DEVICE_ORDER=PCI_BUS_ID``
(the order of ``nvidia-smi``).
``adapter_index`` (an index) or ``adapter`` (a name) in the trial's config
overrides the choice.
"""

from __future__ import annotations

import glob
import json
import math
import os
import shutil
import signal
import tempfile
from pathlib import Path
from typing import Any

import ray
from ray import tune

from gridnav._core import DeviceError
from gridnav.run import Run, adapter_index_for_local_rank, resolve_config

#: The trainable's own keys (no dot) and their defaults.
OPTIONS: dict[str, Any] = {
    # A built-in preset and a TOML file, under the trial's gridnav keys.
    "preset": None,
    "config_file": None,
    # The engine: None picks the GPU Ray assigned, or the CPU backend.
    "backend": None,
    "adapter": None,
    "adapter_index": None,
    # Updates between checkpoints given to Tune (the last update always has one).
    "checkpoint_every": 1,
    # Fault injection for tests: the trial's process kills itself with
    # SIGKILL after this update, once (while `fault_marker`, a file it then
    # makes, does not exist), before reporting it.
    "fault_kill_at_update": None,
    "fault_marker": None,
}

SECTIONS = ("env", "agent", "train", "run", "population")

#: The file in a trial checkpoint that says whose it is.
META = "gridnav-tune.json"


def trial_resources(cpu: float = 1, gpu: float | None = None) -> dict[str, float]:
    """The resources of one trial for ``tune.with_resources``: ``cpu`` CPUs
    and one GPU when the cluster has any (``gpu`` sets the count, 0 for none).
    Call it after ``ray.init`` (it starts a local Ray otherwise, as
    ``Tuner.fit`` would)."""
    if gpu is None:
        if not ray.is_initialized():
            ray.init()
        gpu = 1 if ray.cluster_resources().get("GPU", 0) >= 1 else 0
    return {"cpu": cpu, "gpu": gpu} if gpu else {"cpu": cpu}


def pbt_mutations(lr: tuple[float, float] = (1e-4, 1e-1)) -> dict[str, Any]:
    """PBT's ``hyperparam_mutations`` over the learning settings a resume may
    change: the learning rate (log-uniform in ``lr`` on resampling), the
    entropy coefficient and the clip range. Use them with
    ``time_attr="update"`` (see the module's docs)."""
    return {
        "train.lr": tune.loguniform(*lr),
        "train.ent_coef": tune.uniform(0.0, 0.05),
        "train.clip_coef": tune.uniform(0.05, 0.4),
    }


def split_config(config: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """A trial's config as (the trainable's options, gridnav ``section.key``
    values); ValueError on a key that is neither."""
    options = dict(OPTIONS)
    sets: dict[str, Any] = {}
    for key, value in config.items():
        if not isinstance(key, str):
            raise TypeError(f"config keys must be strings, got {key!r}")
        if "." in key:
            sets[key] = _plain(value)
        elif key in SECTIONS and isinstance(value, dict):
            for k, v in value.items():
                sets[f"{key}.{k}"] = _plain(v)
        elif key in OPTIONS:
            options[key] = value
        else:
            raise ValueError(
                f"unknown trial config key '{key}': gridnav keys are 'section.key' "
                f"(e.g. 'train.lr'), the trainable's own are {', '.join(OPTIONS)}"
            )
    return options, sets


def _plain(v: Any) -> Any:
    """NumPy scalars (from search spaces) as the Python values they hold."""
    if hasattr(v, "item") and not isinstance(v, (list, tuple, dict, str)):
        return v.item()
    return v


def _flat(cfg: dict[str, Any]) -> dict[str, Any]:
    return {f"{s}.{k}": v for s, keys in cfg.items() for k, v in keys.items()}


def place(options: dict[str, Any]) -> dict[str, Any]:
    """The ``backend``, ``adapter`` and ``adapter_index`` of a run in this
    trial (see the module's docs)."""
    backend, adapter, index = options["backend"], options["adapter"], options["adapter_index"]
    if backend is None:
        gpus = ray.get_gpu_ids() if ray.is_initialized() else []
        if gpus and adapter is None and index is None:
            try:
                gpu = int(gpus[0])
            except ValueError:
                raise ValueError(
                    f"Ray names this trial's GPU '{gpus[0]}', not by index: set "
                    "'adapter_index' or 'adapter' in the trial's config"
                ) from None
            index = adapter_index_for_local_rank(gpu)
            if index is None:
                raise DeviceError(
                    f"Ray gave this trial GPU {gpu}, but wgpu sees no adapter (see gridnav.adapters())"
                )
        backend = "auto" if gpus or adapter is not None or index is not None else "cpu"
    return {"backend": backend, "adapter": adapter, "adapter_index": index}


def _new_run_dir(root: Path) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    n = 0
    while (root / f"run-{n:03d}").exists():
        n += 1
    return root / f"run-{n:03d}"


def save_checkpoint(run: Run, to: Path, meta: dict[str, Any]) -> None:
    """Writes a checkpoint of ``run`` now and lays it out in ``to`` as a run
    directory: config, every agent's checkpoint file, the metrics so far,
    and ``meta`` in :data:`META`."""
    src = Path(run.dir)
    files = sorted(glob.glob(run.checkpoint()))
    if not files:
        raise RuntimeError(f"the checkpoint of {src} was not written")
    names = ["config.toml", "metrics.csv", "metrics.jsonl"]
    names += [str(Path(f).relative_to(src)) for f in files]
    for agent in sorted(src.glob("agents/agent-*")):
        names += [str(agent.relative_to(src) / n) for n in ("metrics.csv", "metrics.jsonl")]
    for name in names:
        if (src / name).exists():
            (to / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(src / name, to / name)
    (to / META).write_text(json.dumps(meta))


def _resume(d: Path, out: Path, want: dict[str, Any], where: dict[str, Any]) -> Run:
    """A run resumed from the trial checkpoint ``d`` into ``out``, with the
    values of ``want`` (the trial's resolved config) that a resume may change."""
    have = _flat(resolve_config(config=d / "config.toml"))
    want_flat = _flat(want)
    differ = sorted(k for k in want_flat if want_flat[k] != have.get(k))
    changes = {k: want_flat[k] for k in differ if k in Run.RESUME_CHANGEABLE}
    fixed = [k for k in differ if k not in Run.RESUME_CHANGEABLE and k != "train.updates"]
    if fixed:
        shown = ", ".join(f"{k} = {want_flat[k]!r} (checkpoint: {have.get(k)!r})" for k in fixed)
        raise ValueError(
            f"the trial's config differs from its checkpoint's in keys a resume keeps: {shown}; "
            f"only train.updates and {', '.join(Run.RESUME_CHANGEABLE)} can change"
        )
    updates = want["train"]["updates"]
    return Run.resume(
        d,
        out=out,
        updates=updates if updates != have["train.updates"] else None,
        set=changes or None,
        **where,
    )


def _report_dict(metrics: dict[str, Any], meta: dict[str, Any]) -> dict[str, Any]:
    out = {k: (math.nan if v is None else v) for k, v in metrics.items()}
    out["restores"] = meta["restores"]
    out["exploits"] = meta["exploits"]
    return out


def trainable(config: dict[str, Any]) -> None:
    """The Ray Tune function trainable: one gridnav run per trial (see the
    module's docs for the config it takes and what it reports)."""
    options, sets = split_config(config)
    sets.setdefault("run.tensorboard", False)
    preset, config_file = options["preset"], options["config_file"]
    every = int(options["checkpoint_every"])
    if every < 1:
        raise ValueError(f"checkpoint_every must be at least 1, got {every}")
    want = resolve_config(preset=preset, config=config_file, set=sets)
    where = place(options)
    ctx = tune.get_context()
    trial_id = ctx.get_trial_id()
    # Ray runs each trial in a working directory of its own, on the node.
    out = _new_run_dir(Path.cwd() / "gridnav")
    meta = {"trial_id": trial_id, "restores": 0, "exploits": 0}

    ck = tune.get_checkpoint()
    if ck is None:
        run = Run(preset=preset, config=config_file, set=sets, out=out, **where)
    else:
        with ck.as_directory() as d:
            d = Path(d)
            saved = json.loads((d / META).read_text()) if (d / META).exists() else {}
            meta["restores"] = saved.get("restores", 0) + 1
            meta["exploits"] = saved.get("exploits", 0) + (saved.get("trial_id") != trial_id)
            if saved.get("update", 0) >= want["train"]["updates"]:
                # PBT exploited at the last update: the trial has nothing left to run.
                return
            run = _resume(d, out, want, where)
            # Which trial's state this run goes on from, beside its metrics.
            record = {
                "trial_id": saved.get("trial_id"),
                "update": saved.get("update"),
                "checkpoint": ck.path,
                "into": trial_id,
            }
            (out / "restored-from.json").write_text(json.dumps(record) + "\n")

    kill_at, marker = options["fault_kill_at_update"], options["fault_marker"]
    total = run.config["train"]["updates"]
    for metrics in run:
        u = metrics["update"]
        if kill_at is not None and u == kill_at and marker and not os.path.exists(marker):
            Path(marker).write_text(f"killed trial {trial_id} after update {u}\n")
            os.kill(os.getpid(), signal.SIGKILL)
        result = _report_dict(metrics, meta)
        if u % every == 0 or u == total:
            with tempfile.TemporaryDirectory(prefix="gridnav-tune-") as d:
                save_checkpoint(run, Path(d), {**meta, "update": u})
                tune.report(result, checkpoint=tune.Checkpoint.from_directory(d))
        else:
            tune.report(result)
