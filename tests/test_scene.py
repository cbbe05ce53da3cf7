"""Scene validation: every error names the key and the allowed range."""

import warnings

import numpy as np
import pytest
from conftest import scene_dict

from fluidbench.errors import SceneError
from fluidbench.scene import QueryCoverageWarning, Scene, shipped_scenes


@pytest.mark.parametrize("name", ["dam-break", "drop", "column"])
def test_shipped_scenes_load(name):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", QueryCoverageWarning)
        scene = Scene.load(name)
    assert scene.n > 1000
    lo, hi = scene.domain.lo, scene.domain.lo + scene.domain.extent
    assert np.all(scene.positions >= lo) and np.all(scene.positions <= hi)
    assert scene.particle_mass == pytest.approx(scene.sph.rest_density * scene.spacing**3)


def test_shipped_scene_list():
    assert {"dam-break", "drop", "column"} <= set(shipped_scenes())


def test_lattice_counts():
    scene = Scene.from_dict(scene_dict())
    # box 0.4 x 0.4 x 0.4 at spacing 0.05: 8 per axis, cell-centred
    assert scene.n == 512
    assert scene.positions[:, 0].min() == pytest.approx(0.225)


@pytest.mark.parametrize(
    "overrides, words",
    [
        ({"sph.smoothing_length": 0.0}, ["sph.smoothing_length", "> 0"]),
        ({"sph.smoothing_length": -1.0}, ["sph.smoothing_length", "> 0"]),
        ({"sph.dt": 0.0}, ["sph.dt", "> 0"]),
        ({"sph.dt": "fast"}, ["sph.dt", "number"]),
        ({"sph.viscosity": float("nan")}, ["sph.viscosity", "finite"]),
        ({"sph.rest_density": float("inf")}, ["sph.rest_density", "finite"]),
        ({"sph.colour": 3}, ["sph.colour", "not a known key"]),
        ({"bogus": 1}, ["bogus", "not a known key"]),
        ({"grid.cells": 0}, ["grid.cells", ">= 1"]),
        ({"grid.cells": [4, 4]}, ["grid.cells", "3 integers"]),
        ({"grid.cells": 2.5}, ["grid.cells", "integer"]),
        ({"grid.query": "sphere"}, ["grid.query", "corner8", "cell27"]),
        ({"grid.sort": "quick"}, ["grid.sort", "bitonic"]),
        ({"domain.max": [0.0, 1.0, 1.0]}, ["domain.max", "exceed"]),
        ({"domain.min": [0.0, 0.0]}, ["domain.min", "3 numbers"]),
        ({"fluid": [{"min": [0.2, 0.0, 0.2], "max": [0.6, 0.4, 0.6], "spacing": 0.0}]},
         ["fluid[0].spacing", "> 0"]),
        ({"fluid": [{"min": [0.2, 0.0, 0.2], "max": [1.6, 0.4, 0.6], "spacing": 0.05}]},
         ["fluid[0].min and max = ", "outside the domain"]),
        ({"fluid": [{"max": [0.6, 0.4, 0.6], "spacing": 0.05}]},
         ["fluid[0].min is required (a list of 3 numbers)"]),
        ({"fluid": [{"min": [0.2, 0.0, 0.2], "max": [0.21, 0.4, 0.6], "spacing": 0.05}]},
         ["fluid[0]", "no particle"]),
        ({"fluid": []}, ["fluid", "at least one"]),
        ({"surface": {"samples": 1}}, ["surface.samples", ">= 2"]),
        ({"surface": {"iso": float("nan")}}, ["surface.iso", "finite"]),
        ({"surface": {"method": "dual"}}, ["surface.method", "classic"]),
        ({"surface": {"normals": "analytic"}}, ["surface.normals", "gradient", "differences"]),
        ({"backend": "cuda"}, ["backend", "vertex"]),
    ],
)
def test_invalid_scenes_name_key_and_range(overrides, words):
    with pytest.raises(SceneError) as err:
        Scene.from_dict(scene_dict(**overrides), source="bad.toml")
    message = str(err.value)
    assert "\n" not in message
    assert message.startswith("bad.toml: ")
    for word in words:
        assert word in message, message


def test_particles_tables(rng):
    raw = scene_dict(fluid=None)
    pts = rng.uniform(0, 1, size=(10, 3))
    raw["particles"] = [{"position": pts.tolist(), "spacing": 0.05}]
    scene = Scene.from_dict(raw)
    np.testing.assert_array_equal(scene.positions, pts)
    np.testing.assert_array_equal(scene.velocities, 0.0)
    raw["particles"][0]["velocity"] = [[1.0, 0.0, 0.0]]
    with pytest.raises(SceneError, match=r"particles\[0\]\.velocity"):
        Scene.from_dict(raw)
    raw["particles"][0] = {"position": [[2.0, 0.5, 0.5]], "spacing": 0.05}
    with pytest.raises(SceneError, match=r"particles\[0\]\.position.*outside"):
        Scene.from_dict(raw)


def test_mixed_spacings_are_rejected():
    raw = scene_dict()
    raw["fluid"].append({"min": [0.0, 0.6, 0.0], "max": [0.2, 0.8, 0.2], "spacing": 0.04})
    with pytest.raises(SceneError, match=r"fluid\[1\]\.spacing.*0.05"):
        Scene.from_dict(raw)


def test_query_coverage_warns_with_numbers():
    with pytest.warns(QueryCoverageWarning, match=r"corner8.*h <= 0.5 x cell = 0.05.*h = 0.1"):
        Scene.from_dict(scene_dict(**{"grid.query": "corner8", "grid.cells": 10}))
    with warnings.catch_warnings():
        warnings.simplefilter("error", QueryCoverageWarning)
        Scene.from_dict(scene_dict(**{"grid.query": "corner8", "grid.cells": 5}))
        Scene.from_dict(scene_dict(**{"grid.query": "cell27", "grid.cells": 10}))


def test_with_values_revalidates():
    scene = Scene.from_dict(scene_dict())
    assert scene.with_values({"grid.cells": 5}).grid.cells == (5, 5, 5)
    with pytest.raises(SceneError, match="grid.cells"):
        scene.with_values({"grid.cells": -2})


def test_scaled_keeps_ratios():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", QueryCoverageWarning)
        scene = Scene.load("dam-break")
    big = scene.scaled(8 * scene.n)
    assert big.n == pytest.approx(8 * scene.n, rel=0.05)
    assert big.sph.smoothing_length / big.spacing == pytest.approx(
        scene.sph.smoothing_length / scene.spacing)
    assert big.grid.cells == tuple(2 * c for c in scene.grid.cells)


def test_unreadable_and_malformed_files(tmp_path):
    with pytest.raises(SceneError, match="cannot read"):
        Scene.load(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = [")
    with pytest.raises(SceneError, match="not valid TOML"):
        Scene.load(bad)
