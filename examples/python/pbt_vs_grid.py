"""Population Based Training against a plain grid, on the same env-step budget.

Both run the same trials: gridnav runs that start from the same learning
rates (``--lrs``), for the same number of updates, on the same envs. The grid
keeps each trial's values to the end. PBT (Ray Tune's
``PopulationBasedTraining``, synchronous) looks at the trials every
``--interval`` updates: the worst quarter loads the best quarter's checkpoint
(parameters, Adam moments, env states) and goes on with perturbed learning
rate, entropy coefficient and clip range (``gridnav.tune.pbt_mutations()``).
Each side spends trials x updates x num_envs x rollout_len env steps; the
script prints each trial's final mean return (the mean over the last
``--last`` updates, which is less noisy than one update) and the best and
mean of each side.

    python examples/python/pbt_vs_grid.py            # about 3 minutes on 2 cores
    python examples/python/pbt_vs_grid.py --updates 8 --interval 2   # seconds

docs/distributed.md shows what it printed.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import tempfile
from pathlib import Path

# Loopback only for a local Ray (see docs/distributed.md); before Ray is imported.
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")

import ray
from ray import tune
from ray.tune.schedulers import PopulationBasedTraining

import gridnav.run
import gridnav.tune


def space(args, lrs):
    return {
        "preset": "smoke",
        "train.num_envs": args.num_envs,
        "train.rollout_len": args.rollout_len,
        "env.max_steps": args.max_steps,
        "train.updates": args.updates,
        "train.seed": args.seed,
        "train.lr": tune.grid_search(lrs),
        # Given, so that PBT starts from the grid's points (it samples the
        # mutated keys a trial's config leaves out).
        "train.ent_coef": 0.01,
        "train.clip_coef": 0.2,
    }


def fit(args, name, storage, scheduler=None):
    trainable = tune.with_resources(gridnav.tune.trainable, gridnav.tune.trial_resources(cpu=args.cpu_per_trial))
    tuner = tune.Tuner(
        trainable,
        param_space=space(args, args.lrs),
        tune_config=tune.TuneConfig(metric="mean_return", mode="max", scheduler=scheduler),
        run_config=tune.RunConfig(name=name, storage_path=storage, verbose=0),
    )
    results = tuner.fit()
    if results.errors:
        raise RuntimeError(f"{name}: {results.errors}")
    rows = []
    for r in results:
        # A trial's final checkpoint holds its lineage: the metrics of every
        # update that led to its parameters (through the trials it exploited),
        # the config they ended with, and its exploits.
        with r.checkpoint.as_directory() as d:
            d = Path(d)
            history = [json.loads(line) for line in (d / "metrics.jsonl").read_text().splitlines()]
            meta = json.loads((d / gridnav.tune.META).read_text())
            train = gridnav.run.resolve_config(config=d / "config.toml")["train"]
        returns = [h["mean_return"] for h in history[-args.last :] if h["mean_return"] is not None]
        rows.append(
            {
                "final": sum(returns) / len(returns) if returns else float("nan"),
                "env_steps": history[-1]["env_steps"],
                "updates": history[-1]["update"],
                "exploits": meta["exploits"],
                "lr": train["lr"],
                "ent_coef": train["ent_coef"],
                "clip_coef": train["clip_coef"],
            }
        )
    return sorted(rows, key=lambda row: -row["final"])


def show(name, rows, args):
    per_trial = args.updates * args.num_envs * args.rollout_len
    # Each trial runs every update once, its own or, after an exploit, on
    # from another's checkpoint: its final state is always that many steps in.
    assert all(r["env_steps"] == per_trial for r in rows), rows
    print(
        f"{name}: {len(rows)} trials x {args.updates} updates x {args.num_envs} envs x "
        f"{args.rollout_len} steps = {len(rows) * per_trial:,} env steps"
    )
    for r in rows:
        hp = f"lr {r['lr']:.3g}, ent_coef {r['ent_coef']:.3g}, clip_coef {r['clip_coef']:.3g}"
        print(f"  final mean return {r['final']:7.2f}  ({hp}; exploits {r['exploits']})")
    finals = [r["final"] for r in rows]
    print(f"  best {max(finals):.2f}, mean {sum(finals) / len(finals):.2f}")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--lrs", type=float, nargs="+", default=[0.0003, 0.001, 0.003, 0.1])
    p.add_argument("--updates", type=int, default=30)
    p.add_argument("--interval", type=int, default=5, help="updates between PBT's looks at the trials")
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--rollout-len", type=int, default=32)
    p.add_argument("--max-steps", type=int, default=64, help="steps per episode")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--last", type=int, default=5, help="updates the final mean return averages")
    p.add_argument("--cpus", type=int, default=2, help="CPUs of the local Ray")
    p.add_argument("--cpu-per-trial", type=float, default=0.5)
    p.add_argument("--pbt-seed", type=int, default=0, help="seeds PBT's perturbations")
    args = p.parse_args(argv)
    started = not ray.is_initialized()
    if started:
        ray.init(num_cpus=args.cpus, include_dashboard=False, log_to_driver=False)
    try:
        with tempfile.TemporaryDirectory(prefix="gridnav-pbt-") as storage:
            grid = fit(args, "grid", storage)
            # PBT draws its perturbations from Python's random module.
            random.seed(args.pbt_seed)
            pbt = PopulationBasedTraining(
                # gridnav's update count, which a checkpoint carries, not Ray's
                # training_iteration: after an exploit of a trial that was still
                # running, Ray can pair the clone's checkpoint with an earlier
                # result's iteration, and a trial then met its next perturbation
                # on its last update and ended on an earlier checkpoint.
                time_attr="update",
                perturbation_interval=args.interval,
                hyperparam_mutations=gridnav.tune.pbt_mutations(),
                synch=True,
            )
            population = fit(args, "pbt", storage, scheduler=pbt)
    finally:
        if started:
            ray.shutdown()
    show("grid", grid, args)
    show("pbt", population, args)
    return {"grid": grid, "pbt": population}


if __name__ == "__main__":
    main()
