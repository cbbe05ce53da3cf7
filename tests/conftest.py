import os
import secrets

import numpy as np
import pytest

os.environ.setdefault("FLUIDBENCH_GL_BACKEND", "egl")


@pytest.fixture(scope="session")
def ctx():
    from fluidbench import gl

    return gl.context()


@pytest.fixture
def rng(request):
    """Fresh random inputs every run; the seed is in the test report, to replay a failure
    with FLUIDBENCH_SEED=<seed>."""
    seed = int(os.environ.get("FLUIDBENCH_SEED", secrets.randbits(32)))
    request.node.user_properties.append(("seed", seed))
    print(f"FLUIDBENCH_SEED={seed}")
    return np.random.default_rng(seed)


def scene_dict(**overrides):
    """A small valid scene as a dict; overrides are dotted keys."""
    raw = {
        "name": "test",
        "domain": {"min": [0.0, 0.0, 0.0], "max": [1.0, 1.0, 1.0]},
        "sph": {"smoothing_length": 0.1, "rest_density": 1000.0, "speed_of_sound": 20.0,
                "viscosity": 0.05, "gravity": [0.0, -9.81, 0.0], "dt": 2e-4},
        "grid": {"cells": 10, "query": "cell27"},
        "fluid": [{"min": [0.2, 0.0, 0.2], "max": [0.6, 0.4, 0.6], "spacing": 0.05}],
    }
    for dotted, value in overrides.items():
        *tables, key = dotted.split(".")
        node = raw
        for t in tables:
            node = node.setdefault(t, {})
        if value is None:
            node.pop(key, None)
        else:
            node[key] = value
    return raw
