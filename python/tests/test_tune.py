"""gridnav.tune under Ray Tune on a local Ray of 2 CPUs, on loopback only:
trials side by side, a trial killed and restarted from its checkpoint, and
Population Based Training exploiting and exploring."""

import os

# Without it Ray binds to the machine's main address even when told
# 127.0.0.1; it must be set before Ray is imported.
os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"

import json
from pathlib import Path

import numpy as np
import pytest
import ray
from ray import tune
from ray.tune.schedulers import PopulationBasedTraining

import gridnav
import gridnav.run
import gridnav.tune

# The fixed metric names (docs/DESIGN), every one in every report.
NAMES = [
    "update", "env_steps", "sps", "episodes", "mean_return", "targets_per_episode",
    "collisions_per_episode", "actor_loss", "critic_loss", "entropy", "approx_kl",
    "clip_frac", "explained_variance", "grad_norm", "lr",
]
# Milliseconds an update: 6x6 map, 12 envs x 16 steps, episodes of 8 steps
# (each update ends some, so mean_return is a number from update 1 on).
TINY = {
    "preset": "smoke",
    "env.width": 6,
    "env.height": 6,
    "env.max_steps": 8,
    "train.num_envs": 12,
    "train.rollout_len": 16,
    "train.epochs": 1,
    "train.minibatches": 2,
    "train.updates": 4,
}


@pytest.fixture(scope="module")
def local_ray():
    ray.init(address="local", num_cpus=2, include_dashboard=False, _node_ip_address="127.0.0.1",
             log_to_driver=False)
    yield
    ray.shutdown()


def fit(path, name, space, resources=None, **tune_config):
    failure = tune_config.pop("failure", None)
    trainable = tune.with_resources(gridnav.tune.trainable, resources or gridnav.tune.trial_resources())
    tuner = tune.Tuner(
        trainable,
        param_space=space,
        tune_config=tune.TuneConfig(**tune_config),
        run_config=tune.RunConfig(
            name=name,
            storage_path=str(path),
            verbose=0,
            failure_config=tune.FailureConfig(max_failures=failure or 0),
            # The trials' run directories land in their Result.path.
            sync_config=tune.SyncConfig(sync_artifacts=True),
        ),
    )
    results = tuner.fit()
    assert results.errors == [], results.errors
    return results


def gridnav_metrics(m):
    """The reported metrics that do not depend on the clock."""
    return {k: m[k] for k in NAMES if k != "sps"}


def same(a, b):
    """Equal, with NaN equal to NaN (a name whose value is None is NaN)."""
    return a.keys() == b.keys() and all(
        (x != x and y != y) or x == y for x, y in ((a[k], b[k]) for k in a)
    )


def final_checkpoint(result):
    """The tensors of a result's final checkpoint, by agent (one agent: ``[0]``)."""
    with result.checkpoint.as_directory() as d:
        d = Path(d)
        files = sorted(d.glob("checkpoints/*.safetensors")) or sorted(d.glob("agents/*/checkpoints/*.safetensors"))
        return [gridnav.load_checkpoint(f) for f in files]


def test_trial_configs_and_restores_are_checked(tmp_path):
    with pytest.raises(ValueError, match="unknown trial config key 'lr'"):
        gridnav.tune.split_config({"lr": 0.1})
    options, sets = gridnav.tune.split_config(
        {"train": {"lr": np.float64(0.1)}, "env.width": np.int64(9), "preset": "smoke"}
    )
    assert options["preset"] == "smoke" and sets == {"train.lr": 0.1, "env.width": 9}
    assert type(sets["env.width"]) is int
    # No GPU from Ray (none here): the CPU backend.
    assert gridnav.tune.place(options) == {"backend": "cpu", "adapter": None, "adapter_index": None}
    assert gridnav.tune.place({**options, "adapter_index": 0})["backend"] == "auto"

    run = gridnav.Run(preset="smoke", out=tmp_path / "a", backend="cpu")
    next(run)
    ck = tmp_path / "ck"
    ck.mkdir()
    gridnav.tune.save_checkpoint(run, ck, {"trial_id": "t"})
    assert (ck / "checkpoints" / "update-000001.safetensors").is_file()
    assert json.loads((ck / gridnav.tune.META).read_text()) == {"trial_id": "t"}
    where = {"backend": "cpu"}
    want = gridnav.run.resolve_config(preset="smoke", set={"env.width": 9, "train.lr": 0.002})
    with pytest.raises(ValueError, match=r"keys a resume keeps: env.width = 9 \(checkpoint: 8\)"):
        gridnav.tune._resume(ck, tmp_path / "b", want, where)
    want = gridnav.run.resolve_config(preset="smoke", set={"train.lr": 0.002, "train.updates": 9})
    more = gridnav.tune._resume(ck, tmp_path / "c", want, where)
    assert more.config["train"]["lr"] == 0.002 and more.config["train"]["updates"] == 9
    assert [m["update"] for m in more][0] == 2


def test_four_trials_two_at_a_time_report_every_update(local_ray, tmp_path):
    space = {
        **TINY,
        "train.lr": tune.grid_search([0.01, 0.003]),
        "population.agents": tune.grid_search([1, 3]),
    }
    results = fit(tmp_path, "four", space, max_concurrent_trials=2)
    assert len(results) == 4
    seen = set()
    for r in results:
        agents, lr = r.config["population.agents"], r.config["train.lr"]
        seen.add((agents, lr))
        history = r.metrics_dataframe
        assert list(history["update"]) == [1, 2, 3, 4]
        assert list(history["training_iteration"]) == [1, 2, 3, 4]
        assert set(NAMES) <= set(history.columns)
        assert r.metrics["restores"] == 0 and r.metrics["exploits"] == 0
        cks = final_checkpoint(r)
        assert len(cks) == agents and all(c["update"] == 4 for c in cks)
        assert cks[0]["config"]["train"]["lr"] == lr
    assert seen == {(1, 0.01), (1, 0.003), (3, 0.01), (3, 0.003)}

    # A trial runs what gridnav.Run runs outside Ray, bit for bit.
    r = next(r for r in results if r.config["population.agents"] == 1 and r.config["train.lr"] == 0.01)
    options, sets = gridnav.tune.split_config(r.config)
    sets["run.tensorboard"] = False
    direct = list(gridnav.Run(preset="smoke", set=sets, out=tmp_path / "direct", backend="cpu"))
    reported = r.metrics_dataframe.to_dict("records")
    assert len(direct) == len(reported) == 4
    for d, t in zip(direct, reported):
        d = {k: (float("nan") if v is None else v) for k, v in d.items()}
        assert same(gridnav_metrics(d), gridnav_metrics(t))
    ours = gridnav.load_checkpoint(tmp_path / "direct")
    theirs = final_checkpoint(r)[0]
    for k, v in ours["tensors"].items():
        np.testing.assert_array_equal(v, theirs["tensors"][k])


def test_a_killed_trial_restarts_from_its_checkpoint_bit_for_bit(local_ray, tmp_path):
    marker = tmp_path / "killed"
    space = {
        **TINY,
        "train.updates": 6,
        "fault_kill_at_update": tune.grid_search([None, 4]),
        "fault_marker": str(marker),
    }
    results = fit(tmp_path, "kill", space, failure=2)
    assert marker.is_file(), "the trial was never killed"
    by_kill = {r.config["fault_kill_at_update"]: r for r in results}
    whole, killed = by_kill[None], by_kill[4]
    assert whole.metrics["restores"] == 0
    # It died after update 4 and before reporting it: Tune restarted it from update 3's checkpoint.
    assert killed.metrics["restores"] == 1 and killed.metrics["exploits"] == 0
    rows = killed.metrics_dataframe.to_dict("records")
    assert [r["update"] for r in rows] == [1, 2, 3, 4, 5, 6]
    assert [r["restores"] for r in rows] == [0, 0, 0, 1, 1, 1]
    assert len({r["pid"] for r in rows}) == 2
    for a, b in zip(whole.metrics_dataframe.to_dict("records"), rows):
        assert same(gridnav_metrics(a), gridnav_metrics(b)), (a, b)
    a, b = final_checkpoint(whole)[0], final_checkpoint(killed)[0]
    assert a["update"] == b["update"] == 6
    for k, v in a["tensors"].items():
        np.testing.assert_array_equal(v, b["tensors"][k])
    restored = list(Path(killed.path).glob("gridnav/run-*/restored-from.json"))
    assert len(restored) == 1
    assert json.loads(restored[0].read_text())["update"] == 3


def test_pbt_exploits_and_explores(local_ray, tmp_path):
    pbt = PopulationBasedTraining(
        # The lineage's update, as examples/python/pbt_vs_grid.py explains.
        time_attr="update",
        perturbation_interval=2,
        hyperparam_mutations=gridnav.tune.pbt_mutations(),
        synch=True,
    )
    lrs = [0.03, 0.01, 0.003, 0.0003]
    # 5 updates: PBT looks at 2 and 4; the trials then finish.
    space = {**TINY, "train.updates": 5, "train.lr": tune.grid_search(lrs), "train.ent_coef": 0.01, "train.clip_coef": 0.2}
    results = fit(
        tmp_path, "pbt", space, resources={"cpu": 0.5}, scheduler=pbt, metric="mean_return", mode="max"
    )
    assert len(results) == 4
    assert any(r.metrics["exploits"] >= 1 for r in results), "no trial exploited another"
    # Every start from another trial's checkpoint, as its run directory records it.
    exploits = []
    for r in results:
        for f in sorted(Path(r.path).glob("gridnav/run-*/restored-from.json")):
            came = json.loads(f.read_text())
            assert came["into"] in Path(r.path).name
            if came["trial_id"] != came["into"]:
                exploits.append((f.parent, came))
    assert exploits
    log = (tmp_path / "pbt" / "pbt_global.txt").read_text().splitlines()
    assert len(log) >= len(exploits)
    changeable = ("train.lr", "train.ent_coef", "train.clip_coef")
    for n, (run_dir, came) in enumerate(exploits):
        donor = Path(came["checkpoint"])
        assert came["trial_id"] in str(donor) and came["into"] not in str(donor)
        ours = gridnav.run.resolve_config(config=run_dir / "config.toml")
        theirs = gridnav.run.resolve_config(config=donor / "config.toml")
        # Explored: this trial's perturbed values, not the donor's.
        assert ours["train"]["lr"] != theirs["train"]["lr"]
        values = {k: ours["train"][k.split(".")[1]] for k in changeable}
        # Exploited: the updates this run made are those of the donor's
        # checkpoint resumed with these values, outside Ray.
        rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
        rows = [row for row in rows if row["update"] > came["update"]]
        assert rows and rows[0]["update"] == came["update"] + 1
        ref = gridnav.Run.resume(donor, out=tmp_path / f"ref-{n}", set=values, backend="cpu")
        for row in rows:
            want = next(ref)
            assert same(gridnav_metrics(want), gridnav_metrics(row)), (want, row)
        ref.finish()
    assert all(r.metrics["update"] == 5 for r in results)


def test_pbt_vs_grid_example_runs(local_ray):
    import importlib.util

    path = Path(__file__).resolve().parents[2] / "examples" / "python" / "pbt_vs_grid.py"
    spec = importlib.util.spec_from_file_location("pbt_vs_grid", path)
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    # Two trials a side; PBT looks at updates 2 and 4, the worse trial exploiting the better.
    args = ["--lrs", "0.1", "0.0003", "--updates", "5", "--interval", "2", "--num-envs", "12",
            "--rollout-len", "16", "--max-steps", "8", "--last", "2"]
    out = example.main(args)
    steps = {side: sum(r["env_steps"] for r in rows) for side, rows in out.items()}
    # The same budget on both sides: 2 trials x 5 updates x 12 envs x 16 steps.
    assert steps == {"grid": 2 * 5 * 12 * 16, "pbt": 2 * 5 * 12 * 16}
    assert all(r["exploits"] == 0 for r in out["grid"])
    assert any(r["exploits"] >= 1 for r in out["pbt"])
