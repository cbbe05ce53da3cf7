"""The simulator where it is most likely to break: the time step, degenerate particle layouts,
far-from-origin domains, extreme equations of state and viscosities, the buffer limit, long
runs, and random valid scenes (hypothesis)."""

import math
import os

import numpy as np
import pytest
from conftest import particles_scene, scene_dict
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fluidbench import kernels
from fluidbench.errors import DeviceError, DivergedError
from fluidbench.gl import max_elements
from fluidbench.grid import GridSpec
from fluidbench.pipeline import Simulation, check_capacity
from fluidbench.scene import Scene
from fluidbench.stages import step_control
from fluidbench.stages.density import density_reference
from fluidbench.stages.force import step_reference


def run(scene, steps):
    """The state after ``steps`` steps, and the simulated time."""
    sim = Simulation(scene)
    try:
        sim.step(steps)
        return sim.state(), sim.time
    finally:
        sim.release()


def assert_sane(scene, state):
    # walls clamp at the float32 extent, which may lie half a float32 ulp beyond float64's
    extent = scene.domain.extent
    lo, hi = scene.domain.lo, scene.domain.lo + extent + np.spacing(extent.astype(np.float32))
    for key in ("position", "velocity", "density", "pressure"):
        assert np.all(np.isfinite(state[key])), f"{key} not finite"
    assert np.all(state["density"] > 0)
    assert np.all(state["position"] >= lo) and np.all(state["position"] <= hi)


# --------------------------------------------------------------------------- time step


def test_cfl_formulas():
    assert kernels.cfl_dt(0.1, 20.0, 5.0, 0.4) == pytest.approx(0.4 * 0.1 / 25.0)
    assert kernels.cfl_speed_limit(0.1, 20.0, 1e-3, 0.4) == pytest.approx(20.0)
    assert kernels.viscous_dt(0.1, 1000.0, 0.0) == math.inf
    assert kernels.viscous_dt(0.1, 1000.0, 10.0) == pytest.approx(0.03 * 0.01 * 100.0)


def test_dt_cfl_in_scene(rng):
    v = rng.normal(0.0, 2.0, size=(50, 3))
    scene = particles_scene(rng.uniform(0.2, 0.8, (50, 3)), v, **{"sph.dt": "cfl"})
    vmax = np.linalg.norm(v, axis=1).max()
    assert scene.sph.adaptive_dt
    assert scene.sph.dt == pytest.approx(0.4 * 0.1 / (20.0 + vmax))
    with pytest.raises(Exception, match=r'sph.dt .* "cfl"'):
        Scene.from_dict(scene_dict(**{"sph.dt": "fast"}))
    with pytest.raises(Exception, match=r"sph.cfl .* <= 1"):
        Scene.from_dict(scene_dict(**{"sph.cfl": 1.5}))


def test_stable_below_cfl_bound():
    base = Scene.from_dict(scene_dict())
    dt = 0.5 * kernels.cfl_dt(0.1, 20.0, 0.0)
    scene = base.with_values({"sph.dt": dt})
    state, _ = run(scene, 2 * step_control.CHECK_EVERY)
    assert_sane(scene, state)


def test_beyond_cfl_bound_stops_with_clear_error():
    # a step the fluid at rest allows, then a gravity that breaks it within the first step
    scene = Scene.from_dict(scene_dict(**{"sph.dt": 0.5 * kernels.cfl_dt(0.1, 20.0, 0.0),
                                          "sph.gravity": [0.0, -1e5, 0.0]}))
    sim = Simulation(scene)
    with pytest.raises(DivergedError, match=r"diverged at step 1: max speed .* exceeds the CFL"):
        sim.step(step_control.CHECK_EVERY)
    sim.release()


def test_divergence_is_checked_every_k_steps_not_every_step(monkeypatch):
    reads = []
    original = step_control.StepControl.read
    monkeypatch.setattr(step_control.StepControl, "read",
                        staticmethod(lambda state: reads.append(1) or original(state)))
    scene = Scene.from_dict(scene_dict())
    sim = Simulation(scene)
    sim.step(3 * step_control.CHECK_EVERY + 5)
    assert len(reads) == 3
    sim.release()


def test_nan_is_caught_at_its_step():
    scene = Scene.from_dict(scene_dict())
    sim = Simulation(scene)
    sim.step(5)
    v = sim.gpu.velocity.front.read().copy()
    v[7, 1] = np.nan
    sim.gpu.velocity.front.upload(v)
    sim.step(2)
    with pytest.raises(DivergedError, match=r"diverged at step 6: .*not finite"):
        sim.state()
    sim.release()


def test_adaptive_dt_follows_the_cfl_bound(rng):
    pts = rng.uniform(0.3, 0.7, size=(300, 3))
    scene = particles_scene(pts, rng.normal(0.0, 1.0, (300, 3)), **{"sph.dt": "cfl"})
    sim = Simulation(scene)
    total = 0.0
    for _ in range(6):
        dt, time, first, _ = step_control.StepControl.read(sim.gpu)
        assert first < 0
        sim.step(1)
        total += dt
        vmax = float(np.linalg.norm(sim.state()["velocity"], axis=1).max())
        next_dt = step_control.StepControl.read(sim.gpu)[0]
        assert next_dt == pytest.approx(kernels.stable_dt(scene.sph, vmax), rel=1e-5)
    assert sim.time == pytest.approx(total, rel=1e-5)
    sim.release()


# --------------------------------------------------------------------------- extremes


def test_two_coincident_particles():
    scene = particles_scene([[0.5, 0.5, 0.5], [0.5, 0.5, 0.5]])
    state, _ = run(scene, 3)
    assert_sane(scene, state)
    w0 = scene.particle_mass * kernels.poly6_coef(0.1)
    np.testing.assert_allclose(state["density"], 2 * w0, rtol=1e-5)


def test_every_particle_in_one_cell(rng):
    pts = rng.uniform(0.5, 0.6, size=(400, 3))  # cell (5, 5, 5) of 10^3
    scene = particles_scene(pts, **{"sph.dt": "cfl"})
    assert len(np.unique(GridSpec.of(scene).keys_of(pts))) == 1
    sim = Simulation(scene)
    sim.prepare()
    rho, _ = density_reference(scene, pts)
    np.testing.assert_allclose(sim.state()["density"], rho, rtol=1e-4)
    sim.step(step_control.CHECK_EVERY)
    assert_sane(scene, sim.state())
    sim.release()


def test_domain_far_from_origin(rng):
    offset = 1.0e4
    local = rng.uniform(0.0, 1.0, size=(1500, 3))
    local[:50] = np.round(local[:50] * 10) / 10  # exactly on cell faces
    vel = rng.normal(0.0, 0.5, size=local.shape)
    far = particles_scene(local + offset, vel, **{"domain.min": [offset] * 3,
                                                  "domain.max": [offset + 1.0] * 3})
    spec = GridSpec.of(far)
    sim = Simulation(far)
    sim.prepare()
    slots = sim.local_state()
    # the GPU's keys, from its own domain-local float32 positions, against float64 keys
    # (on a cell face float32 and float64 may round to either side: not compared)
    pairs = sim.gpu.pairs.front.read()[: far.n]
    interior = slots["ids"] >= 50
    np.testing.assert_array_equal(pairs[interior, 0],
                                  spec.keys_of(local[slots["ids"][interior]]))
    got = sim.state()
    np.testing.assert_allclose(got["position"], far.positions, rtol=0, atol=1e-6)
    rho, _ = density_reference(far, local)
    np.testing.assert_allclose(got["density"], rho, rtol=1e-4)
    sim.step(1)
    ref = step_reference(far, local, vel)
    np.testing.assert_allclose(sim.state()["position"], ref["position"] + offset, rtol=0,
                               atol=1e-5)
    sim.release()


@pytest.mark.parametrize("overrides", [
    {"sph.speed_of_sound": 1500.0, "sph.dt": "cfl"},  # very stiff: c of real water
    {"sph.speed_of_sound": 0.3, "sph.dt": "cfl"},  # very soft: compresses many-fold
    {"sph.viscosity": 0.0},
    {"sph.viscosity": 2000.0, "sph.dt": "cfl"},  # the viscous bound sets dt
], ids=["stiff", "soft", "inviscid", "viscous"])
def test_extreme_physics_stays_finite(overrides):
    scene = Scene.from_dict(scene_dict(**overrides))
    state, time = run(scene, 3 * step_control.CHECK_EVERY)
    assert_sane(scene, state)
    assert time > 0


def test_large_viscosity_damps_relative_motion(rng):
    # a lattice at the scene's spacing: rest density, so the pressure stays small
    ticks = 0.3 + 0.05 * np.arange(6)
    pts = np.stack(np.meshgrid(ticks, ticks, ticks, indexing="ij"), -1).reshape(-1, 3)
    vel = rng.normal(0.0, 1.0, size=pts.shape)
    scene = particles_scene(pts, vel, **{"sph.viscosity": 500.0, "sph.dt": "cfl",
                                         "sph.gravity": [0.0, 0.0, 0.0]})
    state, _ = run(scene, 20)
    spread = np.linalg.norm(state["velocity"] - state["velocity"].mean(0), axis=1).mean()
    assert spread < 0.5 * np.linalg.norm(vel - vel.mean(0), axis=1).mean()


def test_buffer_limit(monkeypatch, ctx):
    limit = max_elements()
    check_capacity(limit)
    with pytest.raises(DeviceError, match=rf"N = {limit + 1} particles .* limit of {limit}"):
        check_capacity(limit + 1)
    with pytest.raises(DeviceError, match="grid.cells"):
        Simulation(Scene.from_dict(scene_dict(**{"grid.cells": 1024})))
    # the same check at a small limit, where a scene at it can really run
    monkeypatch.setattr("fluidbench.pipeline.max_elements", lambda: 1024)
    at = particles_scene(np.random.default_rng(0).uniform(0, 1, (1024, 3)))
    state, _ = run(at, 1)
    assert_sane(at, state)
    with pytest.raises(DeviceError, match=r"N = 1025 particles"):
        Simulation(particles_scene(np.random.default_rng(0).uniform(0, 1, (1025, 3))))


# --------------------------------------------------------------------------- long runs


def mechanical_energy(scene, state):
    m, g = scene.particle_mass, np.asarray(scene.sph.gravity)
    v = state["velocity"].astype(np.float64)
    return float(np.sum(0.5 * m * np.sum(v * v, axis=1)) - np.sum(m * state["position"] @ g))


def internal_energy(scene, density):
    """Sum of m e(rho), e = int_rho0^rho p / rho^2 for the Tait pressure (zero below rho0,
    where the pressure is clamped): the compression a lattice starts with, and the walls'."""
    sph = scene.sph
    rho0, gamma = sph.rest_density, kernels.GAMMA
    b = kernels.tait_b(rho0, sph.speed_of_sound)
    rho = np.maximum(np.asarray(density, dtype=np.float64), rho0)
    e = b * ((rho ** (gamma - 1) - rho0 ** (gamma - 1)) / (rho0**gamma * (gamma - 1))
             + 1.0 / rho - 1.0 / rho0)
    return float(scene.particle_mass * e.sum())


def total_energy(scene, state):
    return mechanical_energy(scene, state) + internal_energy(scene, state["density"])


def small_column():
    """The shipped column at its resolution (h, spacing, c, dt) but 0.1 x 0.2 x 0.1 of water
    (250 particles): 10,000 steps take a few times less than the whole column's."""
    return Scene.load("column").with_values({
        "domain.max": [0.1, 0.5, 0.1], "grid.cells": [2, 12, 2],
        "fluid": [{"min": [0.0, 0.0, 0.0], "max": [0.1, 0.2, 0.1], "spacing": 0.02}]})


def check_long_run(scene, steps):
    sim = Simulation(scene)
    sim.prepare()
    e0 = total_energy(scene, sim.state())
    # energy above the floor at rest: what the column could release by falling flat
    scale = e0 - mechanical_energy(scene, {"velocity": np.zeros((1, 3)),
                                           "position": np.full((scene.n, 3), 0.0)})
    peak = e0
    for _ in range(steps // 1000):
        sim.step(1000)
        state = sim.state()
        assert_sane(scene, state)
        peak = max(peak, total_energy(scene, state))
    assert sim.steps == steps and len(state["position"]) == scene.n
    sim.release()
    # kinetic + potential + the Tait compression energy may only fall (viscosity, inelastic
    # walls); the density read with a state is that of the step before, so a little slack
    assert peak - e0 < 0.05 * scale, f"energy grew by {(peak - e0) / scale:.1%} of E0"


# These tests found an energy defect: with Mueller's kernels alone (spiky pressure gradient,
# poly6 summation density: not variational) the resting column gained energy from t ~ 0.1 s on,
# up to ~3 E0 by 10,000 steps.  Monaghan's artificial viscosity (force.glsl) removes it.
def test_long_run_small_column():
    # the compute backend: the same physics to float32 rounding, 38 s here against the vertex
    # passes' 58 s (their per-pass overhead dominates at 250 particles); the soak test below
    # runs the report's vertex passes on the whole column
    check_long_run(small_column().with_values({"backend": "compute"}), 10_000)


@pytest.mark.soak
def test_long_run_column():
    check_long_run(Scene.load("column"), 10_000)


# --------------------------------------------------------------------------- properties


@st.composite
def random_scenes(draw):
    offset = draw(st.sampled_from([0.0, -3.0, 1.0e4]))
    extent = np.array(draw(st.lists(st.floats(0.3, 1.0), min_size=3, max_size=3)))
    h = draw(st.floats(0.05, 0.2)) * float(extent.min())
    n = draw(st.integers(1, 300))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    pts = offset + rng.uniform(0.0, 1.0, (n, 3)) * extent
    vel = rng.normal(0.0, draw(st.floats(0.0, 3.0)), (n, 3))
    cells = [max(1, int(e / h * draw(st.sampled_from([0.5, 1.0, 2.0])))) for e in extent]
    return particles_scene(pts, vel, spacing=h / 2, **{
        "domain.min": [offset] * 3, "domain.max": (offset + extent).tolist(),
        "sph.smoothing_length": h, "sph.dt": "cfl", "grid.cells": cells,
        "grid.query": draw(st.sampled_from(["corner8", "cell27"])),
        "grid.keys": draw(st.sampled_from(["linear", "morton"])),
        "sph.viscosity": draw(st.sampled_from([0.0, 0.05, 5.0]))})


@pytest.mark.filterwarnings("ignore::fluidbench.scene.QueryCoverageWarning")
@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(random_scenes())
def test_random_scenes_stay_in_domain_positive_and_sorted(scene):
    sim = Simulation(scene)
    sim.step(step_control.CHECK_EVERY)
    state = sim.state()
    assert_sane(scene, state)
    ids = sim.local_state()["ids"]
    np.testing.assert_array_equal(np.sort(ids), np.arange(scene.n))
    keys = sim.gpu.pairs.front.read()[: scene.n, 0]
    assert np.all(np.diff(keys.astype(np.int64)) >= 0)
    sim.release()


def test_cli_reports_divergence_in_one_line(tmp_path, capsys):
    from fluidbench.cli import main

    scene = tmp_path / "fast.toml"
    scene.write_text(
        "[domain]\nmin = [0.0, 0.0, 0.0]\nmax = [1.0, 1.0, 1.0]\n"
        "[sph]\nsmoothing_length = 0.1\ndt = 1e-3\ngravity = [0.0, -1e5, 0.0]\n"
        "[grid]\ncells = 10\nquery = \"cell27\"\n"
        "[[fluid]]\nmin = [0.2, 0.0, 0.2]\nmax = [0.6, 0.4, 0.6]\nspacing = 0.05\n")
    assert main(["simulate", str(scene), "--steps", "32", "--out",
                 str(tmp_path / "state.npz")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "diverged at step 1: max speed" in err[0]
    assert not (tmp_path / "state.npz").exists()


# --------------------------------------------------------------------------- GPU memory


def _resident_mb():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


def test_a_simulation_releases_on_leaving_its_block():
    with Simulation(Scene.from_dict(scene_dict())) as sim:
        sim.step(1)
        buffer = sim.gpu.position.front.buffer
        assert "InvalidObject" not in type(buffer.mglo).__name__
    assert "InvalidObject" in type(buffer.mglo).__name__


def test_dropped_simulations_free_their_gpu_memory():
    """21 dam-break simulations dropped without release() held about 330 MB of llvmpipe's
    memory when nothing collected them; now Python's collector frees them."""
    import gc

    scene = Scene.load("dam-break")  # its surface is most of its 16 MB
    with Simulation(scene) as sim:
        sim.step(1)
    gc.collect()
    before = _resident_mb()
    for _ in range(21):
        sim = Simulation(scene)
        sim.step(1)
        del sim
        gc.collect()
    assert _resident_mb() - before < 100.0
