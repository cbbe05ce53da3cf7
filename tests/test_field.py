"""The scalar field stage against its float64 reference, on fresh random particle sets."""

import numpy as np
import pytest
from conftest import scene_dict

from fluidbench.errors import InputError
from fluidbench.pipeline import Simulation
from fluidbench.scene import Scene
from fluidbench.stages.field import (
    SampleGrid,
    as_volume,
    field_reference,
    from_volume,
    gpu_field,
)


def particle_scene(rng, n, query, h, cells, lo=(0.0, 0.0, 0.0), extent=1.0, **extra):
    lo = np.asarray(lo, dtype=float)
    pts = lo + rng.uniform(0.0, extent, size=(n, 3))
    raw = scene_dict(**{"grid.query": query, "grid.cells": cells, "sph.smoothing_length": h,
                        "domain.min": lo.tolist(), "domain.max": (lo + extent).tolist(),
                        "fluid": None, **extra})
    raw["particles"] = [{"position": pts.tolist(), "spacing": 0.04}]
    return Scene.from_dict(raw)


def assert_field_close(got, want):
    """Within 1e-4 of the reference, relative to its maximum, for phi and for grad phi."""
    scale_phi = np.abs(want[:, 0]).max()
    scale_grad = np.abs(want[:, 1:]).max()
    assert scale_phi > 0 and scale_grad > 0, "a test field that is zero cannot fail"
    assert np.abs(got[:, 0] - want[:, 0]).max() <= 1e-4 * scale_phi
    assert np.abs(got[:, 1:] - want[:, 1:]).max() <= 1e-4 * scale_grad


@pytest.mark.parametrize("query, h, cells, samples", [
    ("cell27", 0.08, 12, 24), ("corner8", 0.06, 8, 17), ("cell27", 0.1, 10, 2)])
def test_field_matches_reference(ctx, rng, query, h, cells, samples):
    scene = particle_scene(rng, 2000, query, h, cells)
    local = scene.positions - scene.domain.lo
    density = rng.uniform(500.0, 1500.0, size=scene.n)
    got = gpu_field(scene, local, density, samples)
    assert got.shape == (samples**3, 4)
    assert_field_close(got, field_reference(scene, local, density, samples))


def test_field_far_from_origin_and_clustered(ctx, rng):
    # domain.min far from the origin; particles in a clump leave most samples empty
    scene = particle_scene(rng, 1500, "cell27", 0.05, 16, lo=(-300.0, 20.0, 1e3), extent=0.8)
    local = scene.positions - scene.domain.lo
    local = 0.4 + 0.1 * (local - 0.4)
    density = rng.uniform(900.0, 1100.0, size=scene.n)
    got = gpu_field(scene, local, density, 21)
    want = field_reference(scene, local, density, 21)
    assert_field_close(got, want)
    assert np.count_nonzero(want[:, 0]) < 0.5 * len(want)
    np.testing.assert_array_equal(got[want[:, 0] == 0, 0], 0.0)


def test_sample_positions_and_axis_order():
    grid = SampleGrid.from_bounds((1.0, 2.0, 3.0), (2.0, 4.0, 7.0), 5)
    points = grid.local_points() + grid.origin
    s = 5
    i, j, k = 1, 3, 4
    want = np.array([1.0, 2.0, 3.0]) + np.array([1.0, 2.0, 4.0]) * (i, j, k) / 4
    np.testing.assert_allclose(points[i + s * (j + s * k)], want)
    vol = as_volume(points, s)
    np.testing.assert_allclose(vol[i, j, k], points[i + s * (j + s * k)])
    # from_volume is the inverse order, and its gradient is exact on a linear field
    lin = 2.0 * vol[..., 0] - vol[..., 1] + 0.5 * vol[..., 2]
    packed = from_volume(lin, grid.spacing)
    np.testing.assert_allclose(packed[:, 0], lin.reshape(-1, order="F"))
    np.testing.assert_allclose(packed[:, 1:], np.broadcast_to([2.0, -1.0, 0.5], (s**3, 3)),
                               atol=1e-12)


@pytest.mark.parametrize("samples", [1, 0, -3, 2.5, True])
def test_bad_sample_counts(samples):
    with pytest.raises(InputError, match="samples per axis"):
        SampleGrid.from_bounds((0, 0, 0), (1, 1, 1), samples)


def test_pipeline_field_matches_reference_after_steps(ctx):
    raw = scene_dict(**{"surface.samples": 20, "surface.iso": 0.5, "surface.method": "classic"})
    scene = Scene.from_dict(raw)
    sim = Simulation(scene)
    sim.step(3)
    assert {"field", "mesh", "render"} <= set(sim.timings)
    sim.prepare()
    state = sim.local_state()
    want = field_reference(scene, state["position"], state["density"][:, 0], 20)
    assert_field_close(sim.gpu.field.read(), want)
    np.testing.assert_allclose(sim.field(), as_volume(want[:, 0], 20), atol=1e-4)
    sim.release()


@pytest.mark.parametrize("backend, field_backend, bounds", [
    ("compute", "vertex", "fluid"), ("vertex", "compute", "fluid"),
    ("compute", "vertex", "domain")])
def test_the_field_on_the_other_backend_reads_what_the_particle_passes_wrote(
        ctx, backend, field_backend, bounds):
    """[surface] backend apart from the scene's: the field's passes read the positions, the
    densities, the index and the fluid's box that the other backend's passes left (storage
    buffers or their textures), and give the reference field of that state and the same
    field as the scene's own backend would."""
    raw = scene_dict(**{"surface.samples": 18, "surface.bounds": bounds, "backend": backend})
    mixed = Scene.from_dict({**raw, "surface": {**raw["surface"], "backend": field_backend}})
    assert Scene.from_dict(raw).surface.backend == backend  # the default follows the scene's
    runs = []
    for scene in (mixed, Scene.from_dict(raw)):
        with Simulation(scene) as sim:
            sim.step(3)
            sim.prepare()
            runs.append((sim.gpu.field.read(), sim.local_state(),
                         sim.surface.field_stage.kernel))
    (field, state, kernel), (own, _, own_kernel) = runs
    assert (kernel, own_kernel) == (field_backend == "compute", backend == "compute")
    want = field_reference(mixed, state["position"], state["density"][:, 0], 18)
    assert_field_close(field, want)
    np.testing.assert_allclose(field, own, rtol=0, atol=1e-6 * np.abs(own).max())


def test_surface_every_and_absent(ctx):
    scene = Scene.from_dict(scene_dict(**{"surface.samples": 8, "surface.every": 2}))
    sim = Simulation(scene)
    sim.step(1)  # step 0 is due
    assert "field" in sim.timings
    sim.step(1)  # step 1 is not
    assert "field" not in sim.timings and "force" in sim.timings
    sim.release()
    bare = Simulation(Scene.from_dict(scene_dict()))
    assert bare.surface is None
    bare.step(1)
    assert not {"field", "mesh", "render"} & set(bare.timings)
    assert "surface" not in bare.memory()
    bare.release()


@pytest.mark.parametrize("backend, method, reuse", [
    ("vertex", "classic", 0.0), ("compute", "compact", 0.0), ("compute", "geometry", 1e-3)])
def test_normals_by_differences_keep_phi_and_the_mesh(ctx, backend, method, reuse):
    """normals = "differences": the field stage keeps phi alone (the same sum to float32
    rounding: without the gradient the compiler fuses the loop its own way) in a quarter of
    the memory; the mesh is that of phi alone (the float64 reference's triangles, places and
    central-difference normals), on the same grid edges as the SPH gradient's mesh, with
    normals close to its."""
    from fluidbench.stages.mesh import marching_cubes_reference

    raw = {"surface.samples": 22, "surface.method": method, "surface.reuse": reuse,
           "backend": backend}
    out = {}
    for normals in ("gradient", "differences"):
        sim = Simulation(Scene.from_dict(scene_dict(**raw, **{"surface.normals": normals})))
        try:
            sim.step(4)
            sim.prepare()
            out[normals] = (sim.field(), sim.mesh(), sim.gpu.field.components,
                            sim.memory()["surface"], sim.gpu.grid, sim.surface.iso)
        finally:
            sim.release()
    phi, mesh, components, memory, grid, iso = out["differences"]
    np.testing.assert_allclose(phi, out["gradient"][0], rtol=0,
                               atol=1e-6 * np.abs(out["gradient"][0]).max())
    assert (components, out["gradient"][2]) == (1, 4) and memory < out["gradient"][3]
    want = marching_cubes_reference(phi.reshape(-1, order="F"), grid, iso, closed=True)
    assert want.n_triangles > 0
    np.testing.assert_array_equal(mesh.triangle_set(), want.triangle_set())
    np.testing.assert_allclose(mesh.vertices, want.vertices, atol=1e-5 * max(grid.spacing))
    np.testing.assert_allclose(mesh.normals, want.normals, atol=1e-4)
    gradient = out["gradient"][1]
    common, a, b = np.intersect1d(mesh.edges, gradient.edges, return_indices=True)
    assert len(common) >= 0.99 * max(len(mesh.edges), len(gradient.edges))
    cosine = np.einsum("ij,ij->i", mesh.normals[a], gradient.normals[b])
    assert np.median(cosine) > 0.95 and np.abs(mesh.normals[a] - gradient.normals[b]).max() > 1e-3
