"""The Python env's first 1000 steps, held bit for bit: observations,
rewards, terminations and truncations hashed, on each backend and both
dynamics. A change that moves code leaves every hash as it is; one that
changes results on purpose updates GOLDEN and says why (as the Rust
results matrix does, tests/matrix.rs)."""

import hashlib

import numpy as np
import pytest

import gridnav

GOLDEN = {
    ("cpu", "grid"): "0bc094b7a4b62bc2",
    ("cpu", "turtlebot"): "dadb1d9ef6f31329",
    ("vulkan", "grid"): "0bc094b7a4b62bc2",
    ("vulkan", "turtlebot"): "dadb1d9ef6f31329",
}


def first_steps_hash(backend, dynamics, steps=1000, n=7):
    e = gridnav.GridNavVectorEnv(n, preset="smoke", env={"dynamics": dynamics}, backend=backend)
    rng = np.random.default_rng(5)
    h = hashlib.sha256()
    obs, _ = e.reset(seed=3)
    h.update(obs.tobytes())
    for _ in range(steps - 1):
        obs, r, term, trunc, _ = e.step(rng.integers(0, e.single_action_space.n, n))
        for a in (obs, r, term, trunc):
            h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]


@pytest.mark.parametrize("backend,dynamics", sorted(GOLDEN))
def test_first_1000_steps_are_unchanged(backend, dynamics):
    assert first_steps_hash(backend, dynamics) == GOLDEN[(backend, dynamics)]
