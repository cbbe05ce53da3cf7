"""Marching cubes: the derived case table, both GPU forms against the float64 reference, and
the mesh's accuracy on analytic surfaces."""

from collections import Counter

import numpy as np
import pytest
from conftest import analytic_field, assert_same_mesh, gpu_marching_cubes

from fluidbench.errors import InputError
from fluidbench.ply import read_ply, write_ply
from fluidbench.registry import MESH_METHODS
from fluidbench.registry import mesher as make_mesher
from fluidbench.stages import mesh as mesh_module
from fluidbench.stages.field import SampleGrid, from_volume
from fluidbench.stages.mc_tables import (
    CORNERS,
    EDGES,
    FACES,
    MAX_TRIANGLES,
    triangle_counts,
    triangle_table,
)
from fluidbench.stages.mc_tables import face_segments as face_segments_of
from fluidbench.stages.mesh import marching_cubes_reference

FORMS = sorted(MESH_METHODS)


# --------------------------------------------------------------------------- the table


def face_patches(case, face):
    """The inside part of one face as CCW polygons (from outside) of corner and edge points."""
    inside = [(case >> c) & 1 for c in range(8)]
    f = [int(c) for c in face]
    if all(inside[c] for c in f):
        return [[("c", c) for c in f]]
    polygons = []
    for i in range(4):
        if inside[f[i]] and not inside[f[i - 1]]:  # a run of inside corners starts at f[i]
            run, j = [], i
            while inside[f[j % 4]]:
                run.append(f[j % 4])
                j += 1
            entry = ("e", edge(f[i - 1], f[i]))
            leave = ("e", edge(f[(j - 1) % 4], f[j % 4]))
            polygons.append([entry] + [("c", c) for c in run] + [leave])
    return polygons


def edge(a, b):
    return next(e for e, (p, q) in enumerate(EDGES) if {p, q} == {a, b})


def point(key):
    kind, index = key
    if kind == "c":
        return CORNERS[index].astype(float)
    return 0.5 * (CORNERS[EDGES[index, 0]] + CORNERS[EDGES[index, 1]])


@pytest.mark.parametrize("case", range(256))
def test_each_case_closes_the_surface_it_separates(case):
    """The case's triangles plus the inside parts of the cube's faces form a closed, consistently
    oriented surface around the inside corners, with positive volume: the triangles close the
    region they separate, and do so the same way as the neighbouring cell across every face."""
    row = triangle_table()[case]
    assert np.all(row[len(row[row >= 0]):] == -1), "valid slots must come first"
    triangles = [tuple(("e", int(e)) for e in row[k:k + 3]) for k in range(0, 15, 3)
                 if row[k] >= 0]
    assert len(triangles) <= MAX_TRIANGLES
    polygons = [list(t) for t in triangles]
    for face in FACES:
        polygons += face_patches(case, face)
    directed = Counter((p[k], p[(k + 1) % len(p)]) for p in polygons for k in range(len(p)))
    for (a, b), count in directed.items():
        assert count == 1, f"case {case}: edge {a}->{b} used {count} times"
        assert directed[(b, a)] == 1, f"case {case}: edge {a}->{b} has no opposite"
    volume = 0.0
    for p in polygons:
        pts = [point(k) for k in p]
        for k in range(1, len(pts) - 1):
            volume += np.dot(pts[0], np.cross(pts[k], pts[k + 1])) / 6.0
    if case == 0:
        assert not polygons
    else:
        assert volume > 0.0, f"case {case}: inside region has volume {volume}"
    # a triangle edge between two points of one face is that face's iso segment: any other
    # chord would lie in the face, where the neighbouring cell may draw it too
    segments = {frozenset(seg) for face in FACES for seg in face_segments_of(case, face)}
    for tri in triangles:
        for k in range(3):
            a, b = tri[k][1], tri[(k + 1) % 3][1]
            if any({*EDGES[a], *EDGES[b]} <= set(face) for face in FACES.tolist()):
                assert frozenset((a, b)) in segments, f"case {case}: chord {a}-{b} in a face"
    # every edge with a sign change carries a vertex, and no other edge does
    inside = [(case >> c) & 1 for c in range(8)]
    crossing = {e for e, (a, b) in enumerate(EDGES) if inside[a] != inside[b]}
    assert set(row[row >= 0].tolist()) == crossing


def test_table_shape_and_complements():
    table = triangle_table()
    assert table.shape == (256, 16) and table.dtype == np.int32
    counts = triangle_counts()
    assert counts[0] == counts[255] == 0 and counts.max() == MAX_TRIANGLES
    # a single inside (or outside) corner is one triangle, in all 16 such cases
    for c in range(8):
        assert counts[1 << c] == 1 and counts[255 ^ (1 << c)] == 1


# --------------------------------------------------------------------------- fields


@pytest.mark.parametrize("form", FORMS)
@pytest.mark.parametrize("kind, samples", [("sphere", 33), ("torus", 40), ("blob", 29),
                                           ("noise", 12)])
@pytest.mark.parametrize("layout", ["phi+grad", "phi"])
def test_gpu_forms_equal_reference(ctx, rng, form, kind, samples, layout):
    """Both field layouts: (phi, grad phi), and phi alone with the gradient by central
    differences on the GPU (from_volume's, so the two references are the same mesh)."""
    grid, field, _ = analytic_field(kind, samples, rng)
    if layout == "phi":
        field = field[:, 0]
    want = marching_cubes_reference(field, grid, 0.0)
    assert want.n_triangles > 0
    assert_same_mesh(gpu_marching_cubes(field, grid, 0.0, form), want, grid.spacing)


def test_phi_alone_takes_the_gradient_by_central_differences(ctx, rng):
    """The reference of phi alone equals that of from_volume's field; a field whose stored
    gradient is something else gives other normals, so the layout really is read."""
    grid, field, _ = analytic_field("blob", 21, rng)
    alone = marching_cubes_reference(field[:, 0], grid, 0.0)
    assert_same_mesh(alone, marching_cubes_reference(field, grid, 0.0), grid.spacing)
    skewed = field.copy()
    skewed[:, 1:] = rng.normal(size=(grid.n, 3))
    for form in FORMS:
        got = gpu_marching_cubes(skewed[:, 0], grid, 0.0, form)
        assert_same_mesh(got, alone, grid.spacing)
        other = gpu_marching_cubes(skewed, grid, 0.0, form)
        assert np.abs(other.normals - alone.normals).max() > 0.1


def test_forms_agree_with_each_other_at_an_offset_iso(ctx, rng):
    grid, field, _ = analytic_field("blob", 26, rng)
    meshes = [gpu_marching_cubes(field, grid, 0.1, form) for form in FORMS]
    np.testing.assert_array_equal(meshes[0].triangle_set(), meshes[1].triangle_set())


def test_capture_in_several_chunks(ctx, rng, monkeypatch):
    grid, field, _ = analytic_field("torus", 30, rng)
    want = marching_cubes_reference(field, grid, 0.0)
    monkeypatch.setattr(mesh_module, "CAPTURE_BYTES", 500 * 15 * mesh_module.VERTEX.itemsize)
    for form in FORMS:
        assert_same_mesh(gpu_marching_cubes(field, grid, 0.0, form), want, grid.spacing)


def test_noise_mesh_is_closed_and_oriented(ctx, rng):
    grid, field, _ = analytic_field("noise", 14, rng)
    mesh = marching_cubes_reference(field, grid, 0.0)
    assert np.all(mesh.edge_use() == 2)
    directed = np.concatenate([mesh.faces[:, [0, 1]], mesh.faces[:, [1, 2]], mesh.faces[:, [2, 0]]])
    assert len(np.unique(directed, axis=0)) == len(directed), "inconsistent winding"
    assert mesh.volume() > 0


def test_sphere_accuracy_at_64(ctx, rng):
    from skimage.measure import marching_cubes

    grid, field, info = analytic_field("sphere", 64, rng)
    r = info["radius"]
    for form in FORMS:
        mesh = gpu_marching_cubes(field, grid, 0.0, form)
        assert abs(mesh.area() / (4 * np.pi * r * r) - 1) < 0.01
        assert abs(mesh.volume() / (4 / 3 * np.pi * r**3) - 1) < 0.01
        assert np.all(mesh.edge_use() == 2)
        # normals from the gradient point outwards, along the radius
        centre = mesh.vertices.mean(axis=0)
        radial = mesh.vertices - centre
        radial /= np.linalg.norm(radial, axis=1, keepdims=True)
        assert np.einsum("ij,ij->i", mesh.normals, radial).min() > 0.95
    values = field[:, 0].reshape((64,) * 3, order="F")
    _, faces, _, _ = marching_cubes(values, 0.0, method="lorensen")
    assert abs(mesh.n_triangles - len(faces)) <= 0.01 * len(faces)


def test_empty_and_full_fields_have_no_triangles(ctx):
    grid = SampleGrid.from_bounds((0, 0, 0), (1, 1, 1), 6)
    for value in (-1.0, 1.0):
        field = np.zeros((grid.n, 4))
        field[:, 0] = value
        for form in FORMS:
            assert gpu_marching_cubes(field, grid, 0.0, form).n_triangles == 0
        assert marching_cubes_reference(field, grid, 0.0).n_triangles == 0


def test_bad_inputs(ctx):
    grid = SampleGrid.from_bounds((0, 0, 0), (1, 1, 1), 4)
    field = np.zeros((grid.n, 4))
    with pytest.raises(InputError, match="iso"):
        gpu_marching_cubes(field, grid, float("nan"))
    with pytest.raises(InputError, match="iso"):
        marching_cubes_reference(field, grid, float("inf"))
    with pytest.raises(InputError, match="shape"):
        gpu_marching_cubes(field[:-1], grid, 0.0)
    with pytest.raises(InputError, match="is not one of classic, geometry, compact"):
        make_mesher("dual")
    with pytest.raises(InputError, match="upper corner"):
        SampleGrid.from_bounds((0, 0, 0), (1, 0, 1), 4)


def test_ply_round_trip(ctx, rng, tmp_path):
    grid, field, _ = analytic_field("torus", 20, rng)
    mesh = marching_cubes_reference(field, grid, 0.0)
    path = tmp_path / "torus.ply"
    write_ply(path, mesh.vertices, mesh.normals, mesh.faces, "a torus")
    vertices, normals, faces = read_ply(path)
    assert path.read_bytes().startswith(b"ply\nformat binary_little_endian 1.0\ncomment a torus")
    np.testing.assert_allclose(vertices, mesh.vertices, atol=1e-6)
    np.testing.assert_allclose(normals, mesh.normals, atol=1e-6)
    np.testing.assert_array_equal(faces, mesh.faces)


def test_closed_form_closes_fluid_resting_on_walls(ctx, rng):
    """A pool filling the bottom of the domain: open marching cubes leaves its sides and floor
    out; the closed form (a scene's surface) closes them just inside the walls."""
    s = 24
    grid = SampleGrid.from_bounds((0, 0, 0), (1, 1, 1), s)
    x = np.linspace(0.0, 1.0, s)
    X, Y, Z = np.meshgrid(x, x, x, indexing="ij")
    depth = rng.uniform(0.3, 0.5)
    values = 1.0 / (1.0 + np.exp((Y - depth - 0.05 * np.sin(6 * X + 3 * Z)) / 0.03))
    field = from_volume(values, grid.spacing)
    open_mesh = marching_cubes_reference(field, grid, 0.5)
    assert np.any(open_mesh.edge_use() == 1), "an open pool has a boundary"
    want = marching_cubes_reference(field, grid, 0.5, closed=True)
    assert np.all(want.edge_use() == 2)
    h = grid.spacing[0]
    assert abs(want.volume() - (1 - h) ** 2 * (depth - h / 2)) < 0.05 * depth
    for form in FORMS:
        assert_same_mesh(gpu_marching_cubes(field, grid, 0.5, form, closed=True), want,
                         grid.spacing)
