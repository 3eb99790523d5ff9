"""`Policy.act` on the engine (the `act` kernel) against the kernel's CPU
twin on the host, from the same sampling stream, on the CPU backend and on
the adapter; and bad observations refused."""

import numpy as np
import pytest

import gridnav


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    out = tmp_path_factory.mktemp("policy") / "run"
    list(gridnav.Run(preset="smoke", set={"train.updates": 2}, out=out, backend="cpu"))
    return out


@pytest.fixture(scope="module")
def observations():
    # An odd batch of real observations, and one of random ones.
    env = gridnav.GridNavVectorEnv(301, preset="smoke", backend="cpu")
    obs, _ = env.reset(seed=4)
    for a in np.random.default_rng(0).integers(0, 4, size=(5, 301)):
        obs, *_ = env.step(a)
    env.close()
    noise = np.random.default_rng(1).random((67, obs.shape[1]), dtype=np.float32)
    return [obs, noise]


def test_act_on_the_engine_equals_the_cpu_twin(checkpoint, observations, backend):
    engine = gridnav.Policy.load(checkpoint, seed=7, backend=backend)
    host = gridnav.Policy.load(checkpoint, seed=7, backend="cpu")
    assert ("CPU backend" in engine.engine) == (backend == "cpu"), engine.engine
    for obs in observations:
        for greedy in (True, False):
            a, logp = engine.act_with_logp(obs, greedy)
            ha, hlogp = host.act_on_host(obs, greedy)
            assert a.dtype == np.int64 and logp.dtype == np.float32 and a.shape == (len(obs),)
            np.testing.assert_array_equal(a, ha)
            if backend == "cpu":
                np.testing.assert_array_equal(logp, hlogp)
            else:
                np.testing.assert_allclose(logp, hlogp, rtol=0, atol=1e-5)
            assert np.all(logp <= 0)
    # The same seed draws the same actions, another seed others.
    draw = lambda seed: gridnav.Policy.load(checkpoint, seed=seed, backend=backend).act(observations[0])
    first = draw(7)
    np.testing.assert_array_equal(first, draw(7))
    assert not np.array_equal(first, draw(8)) and len(np.unique(first)) > 1
    one_a, one_logp = engine.act_with_logp(observations[0][3], greedy=True)
    assert one_a == host.act(observations[0][3:4], greedy=True)[0] and one_logp <= 0


def test_bad_observations_raise_value_error(checkpoint, backend):
    policy = gridnav.Policy.load(checkpoint, backend=backend)
    od = policy.obs_dim
    with pytest.raises(ValueError, match=f"observations of 3 features for a policy of {od}"):
        policy.act(np.zeros((2, 3), dtype=np.float32))
    with pytest.raises(ValueError, match=r"observations must be \[B, 12\]"):
        policy.act(np.zeros((2, 3, od), dtype=np.float32))
    with pytest.raises(ValueError, match="unknown backend 'nope'"):
        gridnav.Policy.load(checkpoint, backend="nope")
    assert policy.act(np.zeros((5, od)), greedy=True).shape == (5,)
