"""Only what a scene uses is built: unused physics terms are compiled out, not multiplied by
zero, and the memory report counts what was allocated."""

import shutil
import subprocess

import numpy as np
import pytest
from conftest import scene_dict

from fluidbench import glsl, kernels
from fluidbench.errors import SceneError
from fluidbench.gl import GpuArray, PingPong
from fluidbench.pipeline import Simulation
from fluidbench.scene import Scene
from fluidbench.stages import State
from fluidbench.stages.step_control import (
    CHECK_EVERY,
    FluidBounds,
    FluidBoundsCompute,
    bounds_reference,
)


def preprocessed(name, scene, **defines):
    """A shader after the preprocessor: what the compiler really sees."""
    glslang = shutil.which("glslangValidator")
    if glslang is None:
        pytest.skip("glslangValidator not installed")
    source = glsl.source(name, "vertex", {**kernels.shader_defines(scene), **defines})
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
        assert memory["particles"] == sum(a.nbytes for name, a in sim.gpu.arrays().items()
                                          if name not in ("clock", "bounds")) > 16 * sim.n * 2
        assert "surface" not in memory  # no [surface] table: no field or mesh buffers
    assert large.memory()["particles"] > 8 * small.memory()["particles"]
    small.release()
    large.release()


def test_scene_cost_variants(ctx):
    from fluidbench.bench import catalog, scene_cost

    params = {"scene": "dam-break", "N": 600, "C": 0, "query": "corner8", "S": 12}
    measured = {}
    for variant in scene_cost.VARIANTS:
        workload = catalog.make("scene_cost", variant, params)
        try:
            assert workload.run()["frame"] > 0
            measured[variant] = (workload.info()["memory"], workload.sim)
            if "surface" in scene_cost.VARIANTS[variant]:  # no [surface] table
                assert workload.sim.surface is None
            else:
                assert workload.sim.surface.every == workload.period
        finally:
            workload.close()
    assert measured["physics"][0] < measured["everything"][0] == measured["inviscid"][0]
    # mirror walls compute their images: no memory beyond the physics'
    assert measured["mirror"][0] == measured["still-water"][0] == measured["physics"][0]
    # phi alone: the field's two copies (buffer and texture) a quarter as large
    field_bytes = measured["fluid-bounds"][1].gpu.grid.n * 2 * 4
    assert measured["fluid-bounds"][0] - measured["phi-alone"][0] == 3 * field_bytes


# --------------------------------------------------------------------------- walls


def test_walls_within_names_each_reachable_wall():
    extent = np.array([1.0, 2.0, 0.5])
    assert kernels.walls_within([0.4, 0.4, 0.2], [0.6, 1.6, 0.3], extent, 0.1) == 0
    # each wall alone, the box within reach of it
    cases = [([0.05, 1, 0.25], [0.5, 1, 0.25], 1), ([0.5, 1, 0.25], [0.95, 1, 0.25], 2),
             ([0.5, 0.05, 0.25], [0.5, 1, 0.25], 4), ([0.5, 1, 0.25], [0.5, 1.95, 0.25], 8),
             ([0.5, 1, 0.05], [0.5, 1, 0.25], 16), ([0.5, 1, 0.25], [0.5, 1, 0.45], 32)]
    for lo, hi, bit in cases:
        assert kernels.walls_within(lo, hi, extent, 0.1) == bit
    assert kernels.walls_within([0, 0, 0], list(extent), extent, 0.0) == kernels.ALL_WALLS
    # a box the GPU could not reduce (NaN) keeps every wall
    assert kernels.walls_within([np.nan, 0.5, 0.2], [0.6, 0.6, 0.3], extent, 0.1) == 63


@pytest.mark.parametrize("walls, absent", [(0, "axis_walls(p"), (1, "far . x")])
def test_walls_out_of_reach_are_compiled_out(walls, absent):
    scene = Scene.from_dict(scene_dict())
    for name in ("density", "force"):
        assert absent in preprocessed(name, scene)
        assert absent not in preprocessed(name, scene, WALLS=walls)


@pytest.mark.parametrize("form", [FluidBounds, FluidBoundsCompute])
def test_fluid_bounds_match_reference(ctx, rng, form):
    """The vertex passes' reduction tree and the compute twin's atomics: the reference's
    box bit for bit, over sizes at the tree's level boundaries."""
    extent = np.array([1.0, 0.7, 0.4], dtype=np.float32)
    for n in (1, 15, 16, 17, 256, 257, 1000, int(rng.integers(2, 70000))):
        p = np.zeros((n, 4), dtype=np.float32)
        p[:, :3] = rng.random((n, 3)) * extent
        if n > 2:  # particles on the walls, and a -0.0 from a clamp
            p[0, :3], p[1, :3] = 0.0, extent
            p[2, 0] = -0.0
        state = State(n=n, pairs=None, position=PingPong.like(n, 4), bounds=GpuArray(2, 4))
        bounds = form()
        try:
            state.position.front.upload(p)
            bounds.run(state)
            lo, hi = FluidBounds.read(state)
            ref_lo, ref_hi = bounds_reference(p)
            np.testing.assert_array_equal(lo, ref_lo.astype(np.float32))
            np.testing.assert_array_equal(hi, ref_hi.astype(np.float32))
            # the box texture is what the field pass reads
            texels = np.frombuffer(state.bounds.texture.read(), np.float32).reshape(-1, 4)
            np.testing.assert_array_equal(texels[1, :3], ref_hi.astype(np.float32))
        finally:
            bounds.release()
            state.release()


def _free_drop(**overrides):
    """A block in the middle of a tall domain, falling: no wall in reach at first, the floor
    once it comes down."""
    return Scene.from_dict(scene_dict(**{
        "domain.max": [3.0, 3.0, 3.0], "sph.dt": 5e-4, "grid.cells": 30,
        "fluid": [{"min": [1.35, 0.9, 1.35], "max": [1.65, 1.2, 1.65], "spacing": 0.05,
                   "velocity": [0.0, -10.0, 0.0]}], **overrides}))


def test_walls_out_of_reach_change_nothing(ctx):
    """Compiled-out walls give exactly the run that evaluates every wall while no particle is
    within h of a wall; a wall is never out of the mask while a particle is within h of it;
    and once the fluid is on the floor, the densities with only the reachable walls match
    those with every wall on the same state to float32 rounding (the compiler may round a
    shorter expression differently)."""
    touched, every = (Simulation(_free_drop(**{"sph.walls": w})) for w in ("touched", "all"))
    h = touched.scene.sph.smoothing_length
    extent = touched.scene.domain.extent
    masks = [touched.walls]
    try:
        for _ in range(14):
            touched.step(CHECK_EVERY)
            every.step(CHECK_EVERY)
            masks.append(touched.walls)
            p = touched.local_state()["position"]
            for axis in range(3):
                if not touched.walls & (1 << 2 * axis):
                    assert p[:, axis].min() > h
                if not touched.walls & (1 << (2 * axis + 1)):
                    assert extent[axis] - p[:, axis].max() > h
            if min(p.min(), (extent - p).min()) > h:
                a, b = touched.state(), every.state()
                for key in ("position", "velocity", "density"):
                    np.testing.assert_array_equal(a[key], b[key])
        assert every.walls == kernels.ALL_WALLS
        assert masks[0] == 0 and masks[-1] == 4  # the floor came within reach, and only it
        assert touched.local_state()["position"][:, 1].min() < h  # it did reach the floor
        touched.prepare()
        reachable = touched.local_state()["density"].copy()
        touched._use_walls(kernels.ALL_WALLS)
        touched.prepare()
        np.testing.assert_allclose(reachable, touched.local_state()["density"], rtol=2e-6)
    finally:
        touched.release()
        every.release()


def test_a_wall_compiled_out_in_reach_is_missed(ctx):
    """The define really removes the term: the floor taken out under a resting block."""
    sim = Simulation(Scene.from_dict(scene_dict()))
    try:
        sim.prepare()
        with_floor = sim.local_state()["density"][:, 0].copy()
        sim._use_walls(kernels.ALL_WALLS & ~4)
        sim.prepare()
        without = sim.local_state()["density"][:, 0]
        low = sim.local_state()["position"][:, 1] < sim.scene.sph.smoothing_length
        assert np.all(without[low] < with_floor[low] - 1.0)
        np.testing.assert_array_equal(without[~low], with_floor[~low])
    finally:
        sim.release()


def test_walls_key_is_validated():
    with pytest.raises(SceneError, match="sph.*walls.*touched, all"):
        Scene.from_dict(scene_dict(**{"sph.walls": "some"}))


def test_phi_alone_compiles_the_gradient_out():
    """[surface] normals = "differences": the field pass neither sums nor stores grad phi."""
    scene = Scene.load("dam-break")
    assert "grad +=" in preprocessed("field", scene)
    text = preprocessed("field", scene, PHI_ONLY=1)
    assert "grad" not in text and "out float v_field" in text


# --------------------------------------------------------------------------- bounds = "fluid"


@pytest.mark.parametrize("backend", ["vertex", "compute"])
def test_fluid_bounds_field_is_the_full_field(ctx, backend):
    """The field limited to the fluid's box plus h equals the field over the whole domain,
    and is zero beyond the box."""
    raw = {"surface.samples": 20, "surface.method": "compact", "backend": backend,
           "sph.gravity": [0.0, 0.0, 0.0], "fluid": [{"min": [0.3, 0.2, 0.4],
                                                       "max": [0.55, 0.5, 0.7],
                                                       "spacing": 0.05}]}
    fields, sims = {}, []
    try:
        for bounds in ("domain", "fluid"):
            sim = Simulation(Scene.from_dict(scene_dict(**raw, **{"surface.bounds": bounds})))
            sims.append(sim)
            sim.step(3)
            sim.prepare()
            fields[bounds] = sim.field()
        np.testing.assert_array_equal(fields["fluid"], fields["domain"])
        p = sims[1].local_state()["position"]
        grid = sims[1].gpu.grid
        nodes = [np.arange(grid.samples) * grid.spacing[a] for a in range(3)]
        h = sims[1].scene.sph.smoothing_length
        beyond = [(x < p[:, a].min() - h) | (x > p[:, a].max() + h) for a, x in enumerate(nodes)]
        outside = beyond[0][:, None, None] | beyond[1][None, :, None] | beyond[2][None, None, :]
        assert outside.mean() > 0.3  # the case the option is for: most samples skipped
        assert np.all(fields["fluid"][outside] == 0.0)
        assert np.any(fields["fluid"][~outside] > 0.0)
        # one box of the particles serves the walls' narrowing and the field
        assert sims[1].memory() == sims[0].memory()
    finally:
        for sim in sims:
            sim.release()
