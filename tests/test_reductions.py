"""Only what a scene uses is built: unused physics terms are compiled out, not multiplied by
zero, and the memory report counts what was allocated."""

import shutil
import subprocess

import pytest
from conftest import scene_dict

from fluidbench import gl, kernels
from fluidbench.pipeline import Simulation
from fluidbench.scene import Scene


def preprocessed(name, scene):
    """The force shader after the preprocessor: what the compiler really sees."""
    glslang = shutil.which("glslangValidator")
    if glslang is None:
        pytest.skip("glslangValidator not installed")
    source = gl.shader_source(name, "vertex", kernels.shader_defines(scene))
    out = subprocess.run([glslang, "-E", "--stdin", "-S", "vert"], input=source,
                         capture_output=True, text=True, check=True)
    return out.stdout


@pytest.mark.parametrize("key, value, token", [
    ("sph.viscosity", 0.0, "f_viscosity +="),
    ("sph.gravity", [0.0, 0.0, 0.0], "a += vec3("),
    ("sph.dt", 1e-4, "u_clock"),
])
def test_unused_terms_are_compiled_out(key, value, token):
    used = Scene.from_dict(scene_dict(**{"sph.dt": "cfl"}))
    unused = used.with_values({key: value})
    assert token in preprocessed("force", used)
    assert token not in preprocessed("force", unused)


def test_memory_report_counts_the_allocation(ctx):
    small = Simulation(Scene.from_dict(scene_dict()))
    raw = scene_dict(**{"fluid": [{"min": [0.0, 0.0, 0.0], "max": [1.0, 0.5, 1.0],
                                   "spacing": 0.025}]})
    large = Simulation(Scene.from_dict(raw))
    for sim in (small, large):
        memory = sim.memory()
        assert memory["particles"] == sim.buffers.nbytes > 16 * sim.n * 2
        assert "surface" not in memory  # no [surface] table: no field or mesh buffers
    assert large.memory()["particles"] > 8 * small.memory()["particles"]
    small.release()
    large.release()


def test_scene_cost_variants(ctx):
    from fluidbench.bench import scene_cost, workloads

    params = {"scene": "dam-break", "N": 600, "C": 0, "query": "corner8", "S": 12}
    measured = {}
    for variant in scene_cost.VARIANTS:
        workload = workloads.make("scene_cost", variant, params)
        try:
            assert workload.run()["frame"] > 0
            measured[variant] = (workload.info()["memory"], workload.sim)
            if variant == "physics":
                assert workload.sim.surface is None
            else:
                assert workload.sim.surface.every == workload.period
        finally:
            workload.close()
    assert measured["physics"][0] < measured["everything"][0] == measured["inviscid"][0]
