"""gridnav's exception classes: one base, a subclass per class of
``gridnav::Error``, each raised by a real trigger."""

import json

import pytest

import gridnav


def test_the_classes_and_their_bases():
    assert issubclass(gridnav.GridNavError, Exception)
    for cls, also in (
        (gridnav.ConfigError, ValueError),
        (gridnav.CheckpointError, ValueError),
        (gridnav.DeviceError, RuntimeError),
        (gridnav.Interrupted, None),
    ):
        assert issubclass(cls, gridnav.GridNavError)
        assert cls.__module__ == "gridnav" and cls.__doc__
        if also is not None:
            assert issubclass(cls, also)
        assert getattr(gridnav, cls.__name__) is cls and cls.__name__ in gridnav.__all__
    assert not issubclass(gridnav.DeviceError, ValueError)
    assert not issubclass(gridnav.ConfigError, gridnav.CheckpointError)


def test_a_bad_config_is_a_config_error(tmp_path):
    with pytest.raises(gridnav.ConfigError, match="unknown config key 'train.lrr': did you mean 'train.lr'") as e:
        gridnav.Run(preset="smoke", set={"train.lrr": 1e-3}, out=tmp_path / "x")
    assert isinstance(e.value, ValueError)
    with pytest.raises(gridnav.ConfigError, match="env.width = 100 is out of range"):
        gridnav.GridNavVectorEnv(2, preset="smoke", env={"width": 100}, backend="cpu")
    with pytest.raises(gridnav.ConfigError, match="cannot read the config file"):
        gridnav.run.resolve_config(config=tmp_path / "missing.toml")
    with pytest.raises(gridnav.ConfigError, match="unknown backend 'nope'"):
        gridnav.GridNavEnv(preset="smoke", backend="nope")
    with pytest.raises(gridnav.ConfigError, match="no adapter matches 'no-such-adapter'"):
        gridnav.Run(preset="smoke", adapter="no-such-adapter", out=tmp_path / "y")


def test_a_missing_or_corrupt_checkpoint_is_a_checkpoint_error(tmp_path):
    with pytest.raises(gridnav.CheckpointError, match="cannot read checkpoint") as e:
        gridnav.load_checkpoint(tmp_path / "missing.safetensors")
    assert isinstance(e.value, ValueError) and not isinstance(e.value, gridnav.ConfigError)
    corrupt = tmp_path / "corrupt.safetensors"
    corrupt.write_bytes(b"not a checkpoint at all")
    with pytest.raises(gridnav.CheckpointError, match="not a readable safetensors file"):
        gridnav.load_checkpoint(corrupt)
    with pytest.raises(gridnav.CheckpointError, match="not a readable safetensors file"):
        gridnav.Policy.load(corrupt, backend="cpu")
    with pytest.raises(gridnav.CheckpointError, match="has no checkpoints"):
        gridnav.Run.resume(tmp_path, backend="cpu")
    # A real checkpoint, truncated.
    run = gridnav.Run(preset="smoke", set={"train.updates": 1, "train.num_envs": 64}, out=tmp_path / "r", backend="cpu")
    list(run)
    ck = sorted((tmp_path / "r" / "checkpoints").glob("*.safetensors"))[-1]
    data = open(ck, "rb").read()
    open(ck, "wb").write(data[: len(data) // 2])
    with pytest.raises(gridnav.CheckpointError):
        gridnav.load_checkpoint(ck)
    with pytest.raises(gridnav.CheckpointError):
        gridnav.Run.resume(tmp_path / "r", out=tmp_path / "r2", backend="cpu")


def test_device_classes_are_the_rust_sides():
    listed = gridnav.adapters()
    # An index out of range is the caller's input, as --adapter-index's exit code 2.
    with pytest.raises(gridnav.ConfigError, match="out of range"):
        gridnav.GridNavVectorEnv(2, preset="smoke", adapter_index=len(listed))
    # A backend this machine has no adapter of is the device's.
    missing = next(b for b in ("vulkan", "metal", "dx12", "gl") if all(a["backend"] != b for a in listed))
    with pytest.raises(gridnav.DeviceError, match=f"no {missing} adapter found") as e:
        gridnav.GridNavVectorEnv(2, preset="smoke", backend=missing)
    assert isinstance(e.value, RuntimeError) and not isinstance(e.value, ValueError)
    with pytest.raises(gridnav.DeviceError):
        gridnav.Run(preset="smoke", backend=missing)
    with pytest.raises(gridnav.DeviceError):
        gridnav.Policy.load(_a_checkpoint(), backend=missing)


def _a_checkpoint():
    import tempfile

    out = tempfile.mkdtemp(prefix="gridnav-errors-")
    list(gridnav.Run(preset="smoke", set={"train.updates": 1, "train.num_envs": 64}, out=out + "/r", backend="cpu"))
    return out + "/r"


def test_errors_that_do_not_match_a_class_are_still_gridnav_errors(tmp_path):
    run = gridnav.Run(preset="smoke", set={"train.updates": 1, "train.num_envs": 64}, out=tmp_path / "r", backend="cpu")
    with pytest.raises(gridnav.ConfigError, match="no update has run yet"):
        run.checkpoint()
    list(run)
    with pytest.raises(gridnav.ConfigError, match="the run has finished"):
        run.checkpoint()
    assert json.loads(json.dumps(run.summary()))["status"] == "completed"
