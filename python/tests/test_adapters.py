"""One adapter numbering: ``gridnav.adapters()`` is the list ``gridnav
adapters --json`` prints, and each index opens that same adapter through
``adapter_index`` (envs, Policy, Run) as ``--adapter-index`` does."""

import json
import subprocess

import numpy as np
import pytest

import gridnav
from test_run import gridnav_bin

TINY = {"train.num_envs": 64, "train.rollout_len": 16, "env.width": 8, "env.height": 8, "train.updates": 1}


def cli_list():
    out = subprocess.run([gridnav_bin(), "adapters", "--json"], check=True, capture_output=True, text=True).stdout
    return [json.loads(line) for line in out.splitlines()]


def test_the_python_list_is_the_cli_list():
    listed = gridnav.adapters()
    assert listed, "an adapter should be listed (CI installs lavapipe)"
    assert listed == cli_list()
    assert [a["index"] for a in listed] == list(range(len(listed)))
    for a in listed:
        assert set(a) == {"index", "name", "backend", "type", "pci_bus_id", "driver"}
        assert gridnav.adapters(a["backend"]) == [b for b in listed if b["backend"] == a["backend"]]
    assert gridnav.run.adapters is gridnav.adapters


def test_each_index_opens_that_adapter(tmp_path):
    for a in gridnav.adapters():
        i, label = a["index"], f"{a['name']} ({a['backend']})"
        env = gridnav.GridNavVectorEnv(2, preset="smoke", adapter_index=i)
        assert env.engine.lower() == label.lower(), (env.engine, a)
        env.close()
        run = gridnav.Run(preset="smoke", set=TINY, out=tmp_path / f"run-{i}", adapter_index=i)
        list(run)
        summary = run.summary()
        assert (summary["adapter"], summary["backend"].lower()) == (a["name"], a["backend"])
        policy = gridnav.Policy.load(tmp_path / f"run-{i}", adapter_index=i, backend=a["backend"])
        assert policy.engine.lower() == label.lower()
        obs = np.zeros((3, policy.obs_dim), dtype=np.float32)
        assert policy.act(obs, greedy=True).shape == (3,)
        # The CLI's run on the same index names the same adapter.
        cli = tmp_path / f"cli-{i}"
        sets = [x for k, v in TINY.items() for x in ("--set", f"{k}={v}")]
        subprocess.run(
            [gridnav_bin(), "train", "--preset", "smoke", "--adapter-index", str(i), "--quiet", "--out", str(cli), *sets],
            check=True,
            capture_output=True,
        )
        assert json.loads((cli / "summary.json").read_text())["adapter"] == a["name"]


def test_a_local_rank_takes_the_best_kinds_adapters_in_list_order():
    listed = gridnav.adapters()
    first = gridnav.adapter_index_for_local_rank(0)
    best = listed[first]
    same = [a["index"] for a in listed if (a["type"], a["backend"]) == (best["type"], best["backend"])]
    assert same[0] == first
    for r in range(2 * len(same) + 1):
        assert gridnav.adapter_index_for_local_rank(r) == same[r % len(same)]
    assert gridnav.adapter_index_for_local_rank(0, backend="cpu") is None
    with pytest.raises(gridnav.ConfigError, match="local rank"):
        gridnav.adapter_index_for_local_rank(-1)


def test_bad_indices_are_config_errors(tmp_path):
    n = len(gridnav.adapters())
    for make in (
        lambda: gridnav.GridNavVectorEnv(2, preset="smoke", adapter_index=n),
        lambda: gridnav.GridNavEnv(preset="smoke", adapter_index=n),
        lambda: gridnav.Run(preset="smoke", set=TINY, out=tmp_path / "x", adapter_index=n),
    ):
        with pytest.raises(gridnav.ConfigError, match=f"adapter index {n} is out of range: there") as e:
            make()
        assert isinstance(e.value, ValueError)
    assert not (tmp_path / "x").exists()
    with pytest.raises(gridnav.ConfigError, match="adapter_index must be 0 or more"):
        gridnav.GridNavVectorEnv(2, preset="smoke", adapter_index=-1)
    with pytest.raises(TypeError, match="adapter_index must be an int"):
        gridnav.GridNavVectorEnv(2, preset="smoke", adapter_index="0")
    with pytest.raises(gridnav.ConfigError, match="the CPU backend opens no adapter"):
        gridnav.GridNavVectorEnv(2, preset="smoke", backend="cpu", adapter_index=0)
    for a in gridnav.adapters():
        other = "vulkan" if a["backend"] == "gl" else "gl"
        with pytest.raises(gridnav.ConfigError, match=f"adapter {a['index']} is .*, not a {other} adapter"):
            gridnav.GridNavVectorEnv(2, preset="smoke", backend=other, adapter_index=a["index"])


def test_a_ray_trials_gpu_maps_as_a_local_rank(monkeypatch):
    import gridnav.tune

    options = dict(gridnav.tune.OPTIONS)
    monkeypatch.setattr(gridnav.tune.ray, "is_initialized", lambda: True)
    for gpu in range(3):
        monkeypatch.setattr(gridnav.tune.ray, "get_gpu_ids", lambda gpu=gpu: [str(gpu)])
        want = gridnav.adapter_index_for_local_rank(gpu)
        assert gridnav.tune.place(options) == {"backend": "auto", "adapter": None, "adapter_index": want}
    # An explicit index wins over Ray's GPU.
    assert gridnav.tune.place({**options, "adapter_index": 1})["adapter_index"] == 1
