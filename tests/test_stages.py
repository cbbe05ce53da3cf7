"""Each SPH stage on the GPU against its float64 NumPy reference, on fresh random inputs."""

import numpy as np
import pytest
from conftest import (
    assert_step_matches_reference,
    density_checked,
    random_scene,
    scene_dict,
    sort_state,
)

from fluidbench.grid import GridSpec
from fluidbench.pipeline import Simulation
from fluidbench.scene import Scene
from fluidbench.stages.density import density_reference
from fluidbench.stages.index import cell_start_reference, gpu_cell_start
from fluidbench.stages.sort import bitonic_passes, gpu_sort, sort_reference


def check_sort(keys, fuse=2):
    got_keys, perm = gpu_sort(keys, fuse=fuse)
    want_keys, want_perm = sort_reference(keys)
    np.testing.assert_array_equal(got_keys, want_keys)
    assert np.array_equal(np.sort(perm), np.arange(len(keys))), "not a permutation"
    np.testing.assert_array_equal(keys[perm], got_keys)
    np.testing.assert_array_equal(perm, want_perm)  # ties broken by slot, like the reference


@pytest.mark.parametrize("n", [1, 2, 3, 255, 256, 257, 1023, 1025, 4096, 5000])
def test_bitonic_sort_random_keys(ctx, rng, n):
    check_sort(rng.integers(0, max(2, n // 3), size=n))


@pytest.mark.parametrize("kind", ["equal", "reversed", "sorted", "large"])
def test_bitonic_sort_edge_cases(ctx, rng, kind):
    n = 2**12 + 1
    keys = {"equal": np.full(n, 7), "reversed": np.arange(n)[::-1].copy(),
            "sorted": np.arange(n), "large": rng.integers(0, 2**32 - 1, size=n)}[kind]
    check_sort(keys)


@pytest.mark.parametrize("fuse", [1])
@pytest.mark.parametrize("n", [2, 5, 64, 1000, 3001])
def test_bitonic_sort_with_fewer_fused_steps(ctx, rng, n, fuse):
    check_sort(rng.integers(0, n, size=n), fuse=fuse)


def test_bitonic_pass_count():
    assert bitonic_passes(1) == 0
    assert bitonic_passes(2) == 1
    assert bitonic_passes(1024) == 55
    assert bitonic_passes(1025) == 66
    assert bitonic_passes(1 << 16, fuse=2) == 72


def test_bitonic_sort_runs_the_counted_passes(ctx, rng):
    from fluidbench.gl import PingPong
    from fluidbench.stages.sort import BitonicSort, pairs_for

    keys = rng.integers(0, 100, size=3000)
    buffers = PingPong.like(4096, 2, "u4")
    buffers.front.upload(pairs_for(keys))
    sorter = BitonicSort(fuse=2)
    sorter.run(sort_state(buffers, len(keys)))
    assert sorter.passes == bitonic_passes(len(keys), fuse=2)
    np.testing.assert_array_equal(buffers.front.read()[:3000, 0], np.sort(keys))
    buffers.release()


@pytest.mark.parametrize("n, n_keys", [(1, 1), (1, 8), (1000, 64), (5000, 27), (3000, 4096)])
def test_cell_start_matches_searchsorted(ctx, rng, n, n_keys):
    keys = np.sort(rng.integers(0, n_keys, size=n))
    got = gpu_cell_start(keys, n_keys)
    np.testing.assert_array_equal(got, cell_start_reference(keys, n_keys))
    assert got[-1] == n
    counts = np.diff(got)
    np.testing.assert_array_equal(counts, np.bincount(keys, minlength=n_keys))


@pytest.mark.parametrize("query, h, cells", [("cell27", 0.08, 12), ("corner8", 0.06, 8)])
def test_density_matches_reference(ctx, rng, query, h, cells):
    # cell27 with cell >= h, corner8 with cell >= 2h: the query sees the whole support
    with density_checked(random_scene(rng, 3000, query, h, cells)):
        pass


def test_density_of_lattice_particle_is_near_rest_density(ctx):
    scene = Scene.load("column")
    with Simulation(scene) as sim:
        sim.prepare()
        rho = sim.state()["density"]
        assert abs(np.median(rho) / scene.sph.rest_density - 1.0) < 0.05


@pytest.mark.parametrize("query", ["cell27", "corner8"])
def test_one_step_matches_reference(ctx, rng, query):
    assert_step_matches_reference(random_scene(rng, 2000, query, 0.07,
                                                14 if query == "cell27" else 7))


@pytest.mark.parametrize("backend", ["vertex", "compute"])
def test_one_step_with_more_neighbours_than_the_force_list_holds(ctx, rng, backend):
    # about 50 neighbours a particle within h: some have more than the force pass lists
    # (NEAR_CAP = 64 in force.glsl) and take every candidate again, the others their list
    assert_step_matches_reference(random_scene(rng, 3000, "cell27", 0.16, 6, backend=backend))


def test_particles_on_cell_and_domain_boundaries(ctx):
    # Points exactly on cell faces, on the domain's faces and corners, including domain.max.
    ticks = np.linspace(0.0, 1.0, 11)
    pts = np.stack(np.meshgrid(ticks, ticks, ticks, indexing="ij"), -1).reshape(-1, 3)
    raw = scene_dict(**{"fluid": None, "grid.cells": 10, "sph.smoothing_length": 0.1})
    raw["particles"] = [{"position": pts.tolist(), "spacing": 0.1}]
    scene = Scene.from_dict(raw)
    spec = GridSpec.of(scene)
    keys = spec.keys_of(pts)
    assert keys.min() >= 0 and keys.max() < spec.n_keys
    with Simulation(scene) as sim:
        sim.prepare()
        rho, _ = density_reference(scene, pts)
        np.testing.assert_allclose(sim.state()["density"], rho, rtol=1e-4)
        sim.step(3)
        pos = sim.state()["position"]
        assert np.all(pos >= 0.0) and np.all(pos <= 1.0)


def test_single_particle(ctx):
    raw = scene_dict(**{"fluid": None})
    raw["particles"] = [{"position": [[0.5, 0.5, 0.5]], "spacing": 0.05}]
    scene = Scene.from_dict(raw)
    with Simulation(scene) as sim:
        sim.step(5)
        st = sim.state()
        assert st["position"].shape == (1, 3)
        np.testing.assert_allclose(st["density"], scene.particle_mass * 315 / (64 * np.pi * 0.1**3),
                                   rtol=1e-5)
        # free fall: v = g t (semi-implicit Euler: x gains g dt^2 k(k+1)/2)
        np.testing.assert_allclose(st["velocity"][0, 1], -9.81 * 5 * 2e-4, rtol=1e-5)


def test_state_is_in_particle_id_order(ctx, rng):
    scene = random_scene(rng, 500, "cell27", 0.1, 10)
    with Simulation(scene) as sim:
        sim.prepare()
        np.testing.assert_allclose(sim.state()["position"], scene.positions, atol=1e-6)
        sim.step(2)
        moved = sim.state()["position"]
        assert np.abs(moved - scene.positions).max() < 0.01  # ids did not get shuffled


def test_column_500_steps_stays_finite_inside_and_slows_down(ctx):
    scene = Scene.load("column")
    with Simulation(scene) as sim:
        lo, hi = scene.domain.lo, scene.domain.lo + scene.domain.extent
        peaks = []
        for _ in range(5):
            block = []
            for _ in range(10):
                sim.step(10)
                st = sim.state()
                assert all(np.all(np.isfinite(v)) for v in st.values())
                assert np.all(st["position"] >= lo) and np.all(st["position"] <= hi)
                block.append(float(np.linalg.norm(st["velocity"], axis=1).max()))
            peaks.append(max(block))
        assert sim.steps == 500
        # the start-up transient (lattice over-density, gravity) is the fastest the column moves
        assert peaks[-1] < peaks[0], peaks
