"""Shared settings. Tests that need an adapter ask for backend="vulkan",
which raises (and so fails the test) when there is none: CI installs
lavapipe so that they run."""

import pytest

# A small, fast config: 6x6 open-free random map, 4 rays, short episodes.
SMALL = {"width": 6, "height": 6, "rays": 4, "density": 0.2, "max_steps": 7}


@pytest.fixture(params=["cpu", "vulkan"])
def backend(request):
    return request.param
