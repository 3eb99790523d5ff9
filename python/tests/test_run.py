import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch

import gridnav
import gridnav.torch

ROOT = Path(__file__).resolve().parents[2]
SET = {"train.updates": 4, "run.checkpoint_every": 2}


def gridnav_bin() -> str:
    path = os.environ.get("GRIDNAV_BIN", str(ROOT / "target" / "release" / "gridnav"))
    assert Path(path).is_file(), f"{path} is missing: cargo build --release --bin gridnav (or set GRIDNAV_BIN)"
    return path


def metrics(run_dir: Path) -> list[dict]:
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    for r in rows:
        r.pop("sps")  # wall-clock
    return rows


@pytest.mark.parametrize("backend", ["cpu", "vulkan"])
def test_run_is_bit_identical_to_gridnav_train(tmp_path, backend):
    cli = tmp_path / "cli"
    sets = [a for k, v in SET.items() for a in ("--set", f"{k}={v}")]
    subprocess.run(
        [gridnav_bin(), "train", "--preset", "smoke", "--backend", backend, "--out", str(cli), "--quiet", *sets],
        check=True,
        capture_output=True,
    )
    py = tmp_path / "py"
    run = gridnav.Run(preset="smoke", set=SET, out=py, backend=backend)
    got = list(run)
    assert [m["update"] for m in got] == [1, 2, 3, 4]
    assert set(got[0]) >= {"update", "env_steps", "sps", "episodes", "mean_return", "actor_loss", "lr"}
    # The same metrics, bit for bit (JSON floats round-trip exactly).
    assert metrics(py) == metrics(cli)
    assert [{k: v for k, v in m.items() if k != "sps"} for m in got] == metrics(cli)
    assert (py / "config.toml").read_text() == (cli / "config.toml").read_text()
    for name in ("update-000002.safetensors", "update-000004.safetensors"):
        a = gridnav.load_checkpoint(py / "checkpoints" / name)
        b = gridnav.load_checkpoint(cli / "checkpoints" / name)
        for k in a["tensors"]:
            np.testing.assert_array_equal(a["tensors"][k], b["tensors"][k])
    summary = run.summary()
    assert summary["status"] == "completed" and summary["updates"] == 4
    assert summary == json.loads((py / "summary.json").read_text())


def test_checkpoint_resume_and_summary(tmp_path):
    run = gridnav.Run(preset="smoke", set=SET, out=tmp_path / "a", backend="cpu")
    assert run.last_checkpoint() is None
    with pytest.raises(ValueError, match="no update has run yet"):
        run.checkpoint()
    next(run)
    next(run)
    assert run.last_checkpoint().endswith("update-000002.safetensors")
    assert run.checkpoint() == run.last_checkpoint()
    with pytest.raises(ValueError, match="still going"):
        run.summary()
    assert run.finish()["status"] == "interrupted"
    more = gridnav.Run.resume(tmp_path / "a", updates=4, backend="cpu")
    assert [m["update"] for m in more] == [3, 4]
    assert more.summary()["status"] == "completed"
    # A finished run still answers what it wrote and ran.
    assert more.last_checkpoint() == more.summary()["checkpoint"]
    assert more.last_checkpoint().endswith("update-000004.safetensors")
    assert os.path.exists(more.last_checkpoint())
    assert more.config["train"]["updates"] == 4
    assert more.start_line.startswith("gridnav ")
    # The resumed run gives the uninterrupted run's bits.
    whole = gridnav.Run(preset="smoke", set=SET, out=tmp_path / "b", backend="cpu")
    list(whole)
    assert metrics(tmp_path / "a") == metrics(tmp_path / "b")


def test_load_checkpoint_policy_and_torch(tmp_path):
    list(gridnav.Run(preset="smoke", out=tmp_path / "r", backend="cpu"))
    ck = gridnav.load_checkpoint(tmp_path / "r")
    assert ck["update"] == 6 and ck["config"]["env"]["width"] == 8
    assert ck["tensors"]["actor.0.weight"].shape == (8, 12)
    assert ck["tensors"]["critic.4.weight"].shape == (1, 8)
    actor, critic = gridnav.torch.actor_critic(tmp_path / "r")
    policy = gridnav.Policy.load(tmp_path / "r")
    env = gridnav.GridNavVectorEnv(256, preset="smoke", backend="cpu")
    obs, _ = env.reset(seed=0)
    greedy = policy.act(obs, greedy=True)
    with torch.no_grad():
        logits = actor(torch.from_numpy(obs))
        assert critic(torch.from_numpy(obs)).shape == (256, 1)
    np.testing.assert_array_equal(greedy, logits.argmax(1).numpy())
    sampled = np.stack([policy.act(obs) for _ in range(20)])
    assert sampled.min() >= 0 and sampled.max() < 4 and len(np.unique(sampled)) > 1
    assert policy.act(obs[0], greedy=True) == greedy[0]
    with pytest.raises(ValueError, match="observations of 3 features for a policy of 12"):
        policy.act(np.zeros((2, 3), dtype=np.float32))


def test_bad_checkpoints_and_configs(tmp_path):
    with pytest.raises(ValueError, match="cannot read checkpoint"):
        gridnav.load_checkpoint(tmp_path / "missing.safetensors")
    foreign = tmp_path / "foreign.safetensors"
    foreign.write_bytes(b"not a checkpoint at all")
    with pytest.raises(ValueError, match="not a readable safetensors file"):
        gridnav.load_checkpoint(foreign)
    with pytest.raises(ValueError, match="not a readable safetensors file"):
        gridnav.Policy.load(foreign)
    # A safetensors file of someone else's.
    header = json.dumps({"x": {"dtype": "F32", "shape": [1], "data_offsets": [0, 4]}}).encode()
    other = tmp_path / "other.safetensors"
    other.write_bytes(len(header).to_bytes(8, "little") + header + b"\0\0\0\0")
    with pytest.raises(ValueError, match="not a gridnav checkpoint"):
        gridnav.load_checkpoint(other)
    with pytest.raises(ValueError, match="has no checkpoints"):
        gridnav.load_checkpoint(tmp_path)
    with pytest.raises(ValueError, match="did you mean 'train.lr'"):
        gridnav.Run(preset="smoke", set={"train.lrr": 1e-3}, out=tmp_path / "x")
    with pytest.raises(ValueError, match="no adapter matches 'no-such-adapter'"):
        gridnav.Run(preset="smoke", adapter="no-such-adapter", out=tmp_path / "y")
