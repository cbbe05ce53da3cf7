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


def write_toml(path, raw):
    """``raw`` (tables, arrays of tables, numbers, strings, booleans, lists) as a TOML file."""
    lines = []

    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, list | tuple):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + " }"
        return repr(float(v)) if isinstance(v, float) else str(v)

    def tables(v):
        return isinstance(v, list) and v and all(isinstance(x, dict) for x in v)

    def emit(table, prefix):
        for key, v in table.items():
            if not isinstance(v, dict) and not tables(v):
                lines.append(f"{key} = {value(v)}")
        for key, v in table.items():
            name = f"{prefix}.{key}" if prefix else key
            if isinstance(v, dict):
                lines.append(f"[{name}]")
                emit(v, name)
            elif tables(v):
                for item in v:
                    lines.append(f"[[{name}]]")
                    emit(item, name)

    emit(raw, "")
    path.write_text("\n".join(lines) + "\n")
    return path
