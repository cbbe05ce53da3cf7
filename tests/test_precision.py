"""Half precision: half-float storage of the arrays the passes gather (``gpu.storage``) and
mediump neighbour sums (``gpu.precision``), each against its float64 reference, and the
scenes half floats cannot hold refused."""

import numpy as np
import pytest
from conftest import held_f32, scene_dict

from fluidbench import gl, kernels
from fluidbench.errors import DivergedError, SceneError
from fluidbench.pipeline import Simulation
from fluidbench.scene import Scene
from fluidbench.stages.force import step_reference

SPACING = 0.02


def jittered_column(rng, jitter=0.0005, speed=0.3, **overrides):
    """A 12 x 10 x 12 lattice at 0.02 in a 0.24 x 0.6 x 0.24 tank, each particle moved by up
    to ``jitter`` and given a random velocity: densities within a few % of rest, so the
    pressures stay within half floats (a random cloud's reach 1e5 Pa)."""
    lattice = np.mgrid[0:12, 0:10, 0:12].reshape(3, -1).T * SPACING + SPACING / 2
    points = lattice + rng.uniform(-jitter, jitter, lattice.shape)
    raw = scene_dict(**{"domain.max": [0.24, 0.6, 0.24], "sph.smoothing_length": 2 * SPACING,
                        "grid.cells": [6, 15, 6], "fluid": None, "gpu.storage": "f16",
                        **overrides})
    raw["particles"] = [{"position": points.tolist(), "spacing": SPACING,
                         "velocity": rng.normal(0.0, speed, points.shape).tolist()}]
    return Scene.from_dict(raw)


# --------------------------------------------------------------------------- half floats


@pytest.mark.parametrize("rounding, want", [
    ("nearest", [1.0, 1 + 2**-10, -(1 + 2**-10), 2**-24, np.inf]),
    ("toward zero", [1.0, 1.0, -1.0, 0.0, 65504.0]),
    ("down", [1.0, 1.0, -(1 + 2**-10), 0.0, 65504.0]),
    ("up", [1 + 2**-10, 1 + 2**-10, -1.0, 2**-24, np.inf]),
])
def test_to_half_rounds_as_each_mode_says(rounding, want):
    step = 2.0**-10
    values = [1 + 0.25 * step, 1 + 0.75 * step, -(1 + 0.75 * step), 0.75 * 2**-24, 70000.0]
    np.testing.assert_array_equal(kernels.to_half(values, rounding), want)


@pytest.mark.parametrize("components", [1, 2, 4])
def test_half_texture_holds_the_devices_rounding_and_the_exact_one_float32(ctx, rng,
                                                                            components):
    n = 2 * gl.TEX_WIDTH + 37  # three rows, the last one short
    values = rng.normal(0.0, 300.0, (n, components)).astype(np.float32)
    array = gl.GpuArray(n, components, storage="f16", exact=True)
    try:
        array.upload(values if components > 1 else values[:, 0])
        got = array.read_texture().reshape(n, components)
        want = kernels.to_half(values, gl.half_rounding(components))
        np.testing.assert_array_equal(got, want)
        assert np.any(got != values)  # it did round
        exact = np.frombuffer(array.exact_texture.read(), dtype=np.float32)
        np.testing.assert_array_equal(exact[: n * components], values.reshape(-1))
        # buffer, float32 texture, half texture
        texels = array.texture.width * array.texture.height * components
        assert array.nbytes == array.buffer.size + texels * (4 + 2)
    finally:
        array.release()
    with pytest.raises(ValueError, match="float arrays"):
        gl.GpuArray(4, 1, "i4", storage="f16")


# --------------------------------------------------------------------------- one step


@pytest.mark.parametrize("overrides", [
    {"grid.query": "cell27"},
    {"grid.query": "corner8", "grid.cells": [3, 7, 3]},
    {"grid.query": "cell27", "sph.wall_model": "mirror"},
    {"grid.query": "cell27", "sph.wall_model": "mirror", "sph.wall_condition": "no-slip"},
], ids=["cell27", "corner8", "mirror", "no-slip"])
def test_half_storage_step_matches_its_float64_reference(ctx, rng, overrides):
    """The pair terms see positions, velocities, densities and pressures rounded to half
    floats as this device rounds them, the integrator its float32 state: the float64 step
    of exactly that agrees to float32's rounding, and differs from the float32 storage's."""
    scene = jittered_column(rng, **overrides)
    with Simulation(scene) as sim:
        sim.step(1)
        got = sim.state()
        # how this device rounds each particle array into its half texture
        half = {name: gl.half_rounding(getattr(sim.gpu, name).front.components)
                for name in ("position", "velocity")}
        half["density"] = gl.half_rounding(sim.gpu.density.components)
    local = held_f32(scene.positions - scene.domain.lo)
    velocities = held_f32(scene.velocities)
    ref = step_reference(scene, local, velocities, half=half,
                         density=(got["density"], got["pressure"]))
    # the density pass over half-float positions, against float64 over the same positions
    np.testing.assert_allclose(got["density"], ref["density"], rtol=1e-5)
    vscale = max(1.0, float(np.abs(ref["velocity"]).max()))
    np.testing.assert_allclose(got["velocity"], ref["velocity"], rtol=0, atol=2e-6 * vscale)
    np.testing.assert_allclose(got["position"], ref["position"] + scene.domain.lo, rtol=0,
                               atol=1e-6)
    # half storage is not float32 in disguise: the full-precision step is far off
    full = step_reference(scene, local, velocities)
    assert np.abs(got["velocity"] - full["velocity"]).max() > 100 * 2e-6 * vscale


def test_half_storage_integrates_steps_smaller_than_a_half_float_resolves(ctx):
    """A particle falling from rest moves g dt^2 in its first step, far below a half float's
    step at its height: the integrator's float32 state moves it all the same, as float32
    storage does (one particle: no pair terms to round)."""
    raw = scene_dict(**{"domain.max": [0.24, 0.6, 0.24], "sph.smoothing_length": 0.04,
                        "grid.cells": [6, 15, 6], "fluid": None, "gpu.storage": "f16"})
    raw["particles"] = [{"position": [[0.1, 0.45, 0.1]], "spacing": SPACING}]
    half = Scene.from_dict(raw)
    with Simulation(half) as sim:
        sim.step(1)
        first = 0.45 - sim.state()["position"][0, 1]
    assert first == pytest.approx(9.81 * 2e-4**2, rel=0.1)  # float32 resolves 3e-8 at 0.45
    assert first < 2.0**-12 / 100  # a hundredth of a half float's step there
    states = []
    for scene in (half, half.with_values({"gpu.storage": "f32"})):
        with Simulation(scene) as sim:
            sim.step(50)
            states.append(sim.state())
    np.testing.assert_array_equal(states[0]["position"], states[1]["position"])
    np.testing.assert_array_equal(states[0]["velocity"], states[1]["velocity"])


def test_half_storage_far_from_the_origin_is_the_same_scene(ctx, rng):
    """Positions are domain-local: a tank 1000 m from the origin resolves as finely in half
    floats as one at the origin (the same steps, bit for bit)."""
    near = jittered_column(rng, speed=0.1)
    shift = 1000.0
    raw = dict(near.raw)
    raw["domain"] = {"min": [shift] * 3, "max": [shift + 0.24, shift + 0.6, shift + 0.24]}
    raw["particles"] = [{**raw["particles"][0],
                         "position": (near.positions + shift).tolist()}]
    far = Scene.from_dict(raw)
    finals = []
    for scene in (near, far):
        with Simulation(scene) as sim:
            sim.step(5)
            state = sim.state()
        finals.append((state["position"] - scene.domain.lo, state["velocity"]))
    # the shift is applied in float64 on the host; float32 local positions are the same
    np.testing.assert_allclose(finals[0][0], finals[1][0], rtol=0, atol=2e-5)
    np.testing.assert_allclose(finals[0][1], finals[1][1], rtol=0, atol=1e-3)


def test_half_storage_dam_break_until_its_impact_and_then_a_clear_refusal(ctx):
    """The dam-break's surge (its fastest particles, near 2 m/s) in half storage: finite,
    inside the tank, the front within a spacing of float32's.  Its impact on the far wall
    (5e4 Pa in float32 at N = 2000) takes a pressure past half floats' 65504: the run stops
    with one line naming gpu.storage, not a run into NaN."""
    base = Scene.load("dam-break").scaled(2000).without_surface()
    fronts = []
    for storage in ("f32", "f16"):
        scene = base.with_values({"gpu.storage": storage})
        with Simulation(scene, upto="force") as sim:
            sim.step(round(0.1 / scene.sph.dt))
            state = sim.state()
        x = state["position"] - scene.domain.lo
        assert np.all(np.isfinite(x)) and np.all(np.isfinite(state["velocity"]))
        assert np.all(x >= 0) and np.all(x <= scene.domain.extent)
        assert np.linalg.norm(state["velocity"], axis=1).max() > 1.0
        fronts.append(float(x[:, 0].max()))
    assert abs(fronts[1] - fronts[0]) < base.spacing
    with Simulation(base.with_values({"gpu.storage": "f16"}), upto="force") as sim:
        with pytest.raises(DivergedError, match=r'gpu.storage = "f16" holds pressures up to '
                                                r"65504 Pa"):
            sim.step(round(0.3 / base.sph.dt))
            sim.state()


def test_mediump_surface_stays_within_fp16_of_highp(ctx):
    """mediump reaches the field and marching cubes (fp16 where the device lowers it, as
    llvmpipe does): the field within fp16's rounding of highp's (a few 1e-3 of its range),
    the mesh finite and as large, the particles untouched (their passes stay highp)."""
    base = Scene.load("dam-break").scaled(2000).with_values({"surface.samples": 24})
    results = {}
    for precision in ("highp", "mediump"):
        with Simulation(base.with_values({"gpu.precision": precision})) as sim:
            sim.step(2)
            results[precision] = (sim.state(), sim.gpu.field.read().astype(np.float64),
                                  sim.mesh())
    (state, field, mesh), (state16, field16, mesh16) = results["highp"], results["mediump"]
    for key in state:
        np.testing.assert_array_equal(state[key], state16[key])
    scale = np.abs(field).max(axis=0)
    error = np.abs(field16 - field).max(axis=0) / scale
    assert np.all(error < 2e-2), error
    if "llvmpipe" in gl.renderer():
        assert error.max() > 1e-5  # Mesa lowers mediump to fp16: the trade is real here
    assert np.all(np.isfinite(mesh16.vertices)) and np.all(np.isfinite(mesh16.normals))
    assert abs(len(mesh16.faces) - len(mesh.faces)) <= 0.02 * len(mesh.faces)


# --------------------------------------------------------------------------- refused scenes


@pytest.mark.parametrize("overrides, message", [
    ({"backend": "compute"}, r'gpu.storage = "f16" needs backend = "vertex"'),
    ({"surface": {"samples": 16, "reuse": 0.1}}, r"needs surface.reuse = 0"),
    ({"grid.backend": "compute"}, r'gpu.storage = "f16" needs grid.backend = "vertex"'),
    ({"surface": {"samples": 16, "backend": "compute"}},
     r'gpu.storage = "f16" needs surface.backend = "vertex"'),
    ({"domain.max": [40.0, 1.0, 1.0]}, r"gpu.storage.*steps of 0.0312, coarser than a tenth "
                                       r"of h = 0.1"),
    ({"sph.speed_of_sound": 25.0}, r"gpu.storage.*a pressure of 8.47e\+04 Pa, beyond half "
                                   r"floats' 65504"),
    ({"gpu.precision": "lowp"}, r"gpu.precision = 'lowp' is not one of highp, mediump"),
    ({"gpu.storage": "f64"}, r"gpu.storage = 'f64' is not one of f32, f16"),
    ({"gpu.colour": 1}, r"gpu.colour"),
])
def test_scenes_half_floats_cannot_hold_are_refused_by_key(overrides, message):
    with pytest.raises(SceneError, match=message):
        Scene.from_dict(scene_dict(**{"gpu.storage": "f16", **overrides}))


def test_precision_and_storage_default_to_float32():
    scene = Scene.from_dict(scene_dict())
    assert (scene.gpu.precision, scene.gpu.storage) == ("highp", "f32")
    assert "STORAGE_F16" not in kernels.shader_defines(scene)
    half = Scene.from_dict(scene_dict(**{"gpu.storage": "f16", "gpu.precision": "mediump"}))
    defines = kernels.shader_defines(half)
    assert defines["STORAGE_F16"] == 1 and defines["SURFACE_PRECISION"] == "mediump"


def test_a_page_record_of_half_storage_says_which_texture_each_pass_reads(ctx, rng):
    """The record names each array's storage, and which arrays keep a float32 texture beside
    the half one; a pass input reads it (``exact``) exactly where the native pass does: the
    integrator's own state and the reorder's gather, while the neighbour passes read halves."""
    from fluidbench.web import jobs

    record, _ = jobs.simulation_record(jittered_column(rng), 1, 1)
    arrays = record["arrays"]
    reads: dict[tuple[str, str], set[tuple[str, bool]]] = {}
    for op in (op for ops in record["repetitions"] for op in ops if op["op"] == "pass"):
        program = record["programs"][op["program"]]["name"]
        for name, source in op["inputs"].items():
            array = arrays[source["array"]]
            reads.setdefault((program, name), set()).add((array["storage"], array["exact"],
                                                         bool(source.get("exact"))))
    # (the array's storage, whether it has a float32 texture, whether this input reads it)
    assert reads["reorder", "u_position"] == reads["reorder", "u_velocity"] == {
        ("f16", True, True)}
    assert reads["force", "u_state_position"] == reads["force", "u_state_velocity"] == {
        ("f16", True, True)}
    assert reads["force", "u_position"] == reads["density", "u_position"] == {
        ("f16", True, False)}
    assert reads["force", "u_density"] == {("f16", False, False)}
    assert reads["density", "u_cell_start"] == {("f32", False, False)}
    assert {a["storage"] for a in arrays if a["dtype"] != "f4"} == {"f32"}
