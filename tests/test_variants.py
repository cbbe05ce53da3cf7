"""The variants beyond the report against the same references as the report's stages:
counting and incremental sorts, the compute-shader backend, Z-order keys."""

import dataclasses
import itertools
import warnings

import numpy as np
import pytest
from conftest import (
    analytic_field,
    assert_same_mesh,
    assert_step_matches_reference,
    density_checked,
    gpu_marching_cubes,
    random_scene,
    scene_dict,
    sort_keys,
    sort_state,
)

from fluidbench import kernels
from fluidbench.gl import GpuArray, PingPong
from fluidbench.grid import GridSpec
from fluidbench.pipeline import Simulation
from fluidbench.registry import mesher as make_mesher
from fluidbench.registry import sort_class
from fluidbench.scan import gpu_exclusive_scan
from fluidbench.scene import QueryCoverageWarning, Scene
from fluidbench.stages.density import NEAR_CAP, neighbour_pairs
from fluidbench.stages.field import (
    Field,
    FieldCompute,
    FieldReuse,
    FieldReuseVertex,
    as_volume,
    field_reference,
    field_reuse_reference,
    from_volume,
    reuse_reach,
)
from fluidbench.stages.index import cell_start_reference, gpu_cell_start
from fluidbench.stages.mc_tables import triangle_counts
from fluidbench.stages.mesh import (
    CompactMarchingCubes,
    cube_indices,
    draw_surface,
    marching_cubes_reference,
    upload_field,
)
from fluidbench.stages.render import Frame
from fluidbench.stages.sort import (
    CountingSort,
    IncrementalSort,
    IncrementalSortVertex,
    bitonic_passes,
    incremental_bounds,
    pairs_for,
    sort_reference,
)

VARIANT_SORTS = [("bitonic", "compute"), ("counting", "vertex"), ("incremental", "vertex"),
                 ("incremental", "compute")]
#: the incremental sort in vertex passes (the report's path, WebGL2's) and as compute kernels
INCREMENTAL = [IncrementalSortVertex, IncrementalSort]


def check_sorted(got_keys, perm, keys):
    want_keys, want_perm = sort_reference(keys)
    np.testing.assert_array_equal(got_keys, want_keys)
    np.testing.assert_array_equal(perm, want_perm)  # (key, slot) order: ties by slot


@pytest.mark.parametrize("n", [1, 5, 1023, 1024, 1025, 4097, 300_001])
def test_exclusive_scan(ctx, rng, n):
    values = rng.integers(0, 9, size=n).astype(np.uint32)
    want = np.concatenate([[0], np.cumsum(values)[:-1]]).astype(np.uint32)
    np.testing.assert_array_equal(gpu_exclusive_scan(values), want)


@pytest.mark.parametrize("method, backend", VARIANT_SORTS)
@pytest.mark.parametrize("n", [1, 2, 3, 511, 512, 513, 1023, 1025, 4096, 5000])
def test_sort_variants_random_keys(ctx, rng, method, backend, n):
    keys = rng.integers(0, max(2, n // 3), size=n)
    check_sorted(*sort_keys(keys, method, backend), keys)


@pytest.mark.parametrize("method, backend", VARIANT_SORTS)
@pytest.mark.parametrize("kind", ["equal", "reversed", "sorted", "sparse"])
def test_sort_variants_edge_cases(ctx, rng, method, backend, kind):
    n = 2**12 + 1
    keys = {"equal": np.full(n, 7), "reversed": np.arange(n)[::-1].copy(),
            "sorted": np.arange(n), "sparse": rng.integers(0, 2**20, size=n)}[kind]
    check_sorted(*sort_keys(keys, method, backend), keys)


def test_counting_sort_writes_cell_start(ctx, rng):
    n, n_keys = 3000, 500
    keys = rng.integers(0, n_keys, size=n)
    pairs = PingPong.like(len(pairs_for(keys)), 2, "u4")
    start = GpuArray(n_keys + 1, 1, "i4")
    sorter = CountingSort(keys=n_keys)
    pairs.front.upload(pairs_for(keys))
    sorter.run(sort_state(pairs, n, start))
    np.testing.assert_array_equal(start.read(), cell_start_reference(np.sort(keys), n_keys))
    for thing in (pairs, start, sorter):
        thing.release()


def coherent_steps(rng, sorter, n, n_keys, steps, move):
    """Drive a sort as the Simulation does: particles live in the order of the last sort,
    their keys are recomputed in that order; ``move(keys)`` gives the next step's keys."""
    keys = rng.integers(0, n_keys, size=n)
    pairs = PingPong.like(len(pairs_for(keys)), 2, "u4")
    try:
        for _ in range(steps):
            pairs.front.upload(pairs_for(keys))
            sorter.run(sort_state(pairs, n))
            out = pairs.front.read()[:n]
            check_sorted(out[:, 0].astype(np.int64), out[:, 1].astype(np.int64), keys)
            keys = move(keys[out[:, 1]])  # reorder: slot i now holds the i-th sorted particle
            yield sorter
    finally:
        pairs.release()


@pytest.mark.parametrize("form", INCREMENTAL)
@pytest.mark.parametrize("n", [1, 2, 700, 5000, 20_000])
def test_incremental_sort_coherent_steps(ctx, rng, n, form):
    n_keys = max(1, n // 8)

    def move(keys):  # a few particles step to a neighbouring cell, one far away
        keys = keys.copy()
        step = rng.random(n) < 0.02
        keys[step] = np.clip(keys[step] + rng.choice([-1, 1], step.sum()), 0, n_keys - 1)
        keys[rng.integers(0, n)] = rng.integers(0, n_keys)
        return keys

    moved = [s.moved for s in coherent_steps(rng, form(), n, n_keys, 5, move)]
    assert moved[0] == n  # no previous order: the first sort is the full one
    if n >= 700:
        assert max(moved[1:]) < n // 4  # the later steps were repairs, not the fallback


def test_coherent_sort_workload_starts_from_a_fluid_in_motion(ctx, monkeypatch):
    """incremental_sort's points start from the scene run warm_time simulated seconds (once a
    process, shared by every variant and dt): a dam-break at rest moves no key between cells,
    the falling one does, and the measured steps start from the warm state's particles."""
    from fluidbench.bench import catalog, variants

    monkeypatch.setattr(variants, "_WARM", {})
    params = {"scene": "dam-break", "N": 2000, "C": 0, "query": "corner8", "dt_scale": 2.0,
              "warm_steps": 2}
    moved = {}
    for warm_time in (0.0, 0.04):
        workload = catalog.make("coherent_sort", "incremental",
                                  {**params, "warm_time": warm_time})
        try:
            for _ in range(3):
                assert list(workload.run()) == ["sort"]  # the sort stage alone is recorded
            moved[warm_time] = workload.info()["moved"]
        finally:
            workload.close()
    assert moved[0.0] == 0 < moved[0.04]
    (key,) = variants._WARM
    state = variants._WARM[key]
    assert np.abs(state["velocity"]).max() > 0.1  # falling after 0.04 s
    workload = catalog.make("coherent_sort", "bitonic", {**params, "warm_time": 0.04,
                                                           "warm_steps": 0})
    try:
        assert len(variants._WARM) == 1  # the same warm state, not simulated again
        np.testing.assert_allclose(workload.scene.positions, state["position"], atol=1e-6)
    finally:
        workload.close()


@pytest.mark.parametrize("form", INCREMENTAL)
def test_incremental_sort_teleport_falls_back(ctx, rng, form):
    n, n_keys = 6000, 900
    sorter = form()
    teleports = iter([False, False, True, False])
    fell_back = []
    for s in coherent_steps(rng, sorter, n, n_keys, 4,
                            lambda k: rng.integers(0, n_keys, size=n) if next(teleports) else k):
        fell_back.append(s.fell_back)
    # step 1 full (no history), step 2 nothing moved, step 3 every particle teleported
    assert fell_back == [True, False, False, True]


@pytest.mark.parametrize("backend", ["vertex", "compute"])
def test_cell_start_variants(ctx, rng, backend):
    keys = np.sort(rng.integers(0, 700, size=5000))
    np.testing.assert_array_equal(gpu_cell_start(keys, 700, backend),
                                  cell_start_reference(keys, 700))


@pytest.mark.parametrize("form", INCREMENTAL)
@pytest.mark.parametrize("limit", [0.0, 1.0])
def test_incremental_sort_limit_extremes(ctx, rng, limit, form):
    n, n_keys = 3000, 300

    def shuffle_some(keys):
        keys = keys.copy()
        idx = rng.integers(0, n, size=n // 3)
        keys[idx] = rng.integers(0, n_keys, size=idx.size)
        return keys

    sorter = form(limit=limit)
    fell_back, passes = [], []
    for s in coherent_steps(rng, sorter, n, n_keys, 3, shuffle_some):
        fell_back.append(s.fell_back)
        passes.append(s.passes)
    if form is IncrementalSort:  # mark, scan, plan, split, the network's dispatches, merge
        every_pass, repair = 4 + sorter.scan.dispatches(n + 1) + sorter.n_passes, 0
    else:  # mark, the doubling steps below n, gather, the whole network, merge; a repair
        # gathers the kept pairs too
        every_pass, repair = 1 + (n - 1).bit_length() + 1 + bitonic_passes(n, 2) + 1, 1
    if limit == 0.0:  # any moved key is too many: every step sorts all pairs in full
        assert fell_back == [True, True, True] and passes == [every_pass] * 3
    else:  # no count is too many: never the fallback, though the first step repairs all n
        assert fell_back == [False, False, False]
        assert passes[0] == every_pass + repair
        assert all(p <= every_pass + repair for p in passes)
    sorter.release()


def test_incremental_bounds_cover_every_moved_count():
    assert incremental_bounds(3000, 750) == [0, 1, 2, 4, 8, 16, 32, 64, 128, 256, 512, 750, 3000]
    assert incremental_bounds(1, 0) == [0, 1]
    assert incremental_bounds(8, 8) == [0, 1, 2, 4, 8]  # limit 1: never the fallback


def test_incremental_sort_vertex_takes_every_case(ctx, rng):
    """The vertex form sizes its network by the moved count it reads back: moving exactly m
    particles a step, every case (none moved, one, each power of two and the counts between,
    the limit, one past it) sorts exactly, and one past the limit is the fallback."""
    n, n_keys = 3000, 400
    sorter = IncrementalSortVertex()
    counts = iter([0, 1, 2, 3, 5, 64, 100, 511, 512, 513, 750, 751, 17, 0])
    got = []

    def move(keys):
        m = next(counts, 0)
        keys = keys.copy()
        idx = rng.choice(n, size=m, replace=False)
        keys[idx] = (keys[idx] + rng.integers(1, n_keys, size=m)) % n_keys  # a new key each
        return keys

    for s in coherent_steps(rng, sorter, n, n_keys, 15, move):
        got.append((s.moved, s.fell_back))
    assert got[0] == (n, True)  # no previous order: every key moved, the full sort
    assert [m for m, _ in got[1:]] == [0, 1, 2, 3, 5, 64, 100, 511, 512, 513, 750, 751, 17, 0]
    assert [f for _, f in got[1:]] == [m > 750 for m, _ in got[1:]]
    sorter.release()


def test_sort_class_rejects_unknown_name():
    with pytest.raises(ValueError, match="unknown sort"):
        sort_class("quick")


# --------------------------------------------------------------------------- whole pipeline

PIPELINES = [(backend, sort, keys) for backend in ("vertex", "compute")
             for sort in ("bitonic", "counting", "incremental") for keys in ("linear", "morton")]


@pytest.mark.parametrize("backend, sort, keys", PIPELINES)
def test_pipeline_variant_density_matches_reference(ctx, rng, backend, sort, keys):
    scene = random_scene(rng, 3000, "cell27", 0.08, 12, backend=backend,
                         **{"grid.sort": sort, "grid.keys": keys})
    with density_checked(scene) as sim:
        spec = GridSpec.of(scene)
        keys_now = spec.keys_of(sim.local_state()["position"])
        assert np.all(np.diff(keys_now) >= 0), "particles are not in cell-key order"
        np.testing.assert_array_equal(sim.gpu.cell_start.read(),
                                      cell_start_reference(keys_now, spec.n_keys))


@pytest.mark.parametrize("keys", ["linear", "morton"])
def test_compute_density_lists_every_neighbour_within_h(ctx, rng, keys):
    # h = 0.16 over 3000 points: about 50 neighbours each, some beyond the list's NEAR_CAP
    scene = random_scene(rng, 3000, "cell27", 0.16, 6, backend="compute",
                         **{"grid.keys": keys})
    with Simulation(scene) as sim:
        sim.prepare()
        count, near = sim.gpu.neighbours.read()
        i, j = neighbour_pairs(scene, sim.local_state()["position"].astype(np.float64))
        other = i != j
        np.testing.assert_array_equal(count, np.bincount(i[other], minlength=scene.n))
        assert count.max() > NEAR_CAP > count.min()
        for slot in np.flatnonzero(count <= NEAR_CAP):
            listed = near[slot, :count[slot]].tolist()
            assert len(set(listed)) == len(listed)
            assert set(listed) == set(j[other & (i == slot)].tolist())


@pytest.mark.parametrize("backend, sort, keys", PIPELINES)
def test_pipeline_variant_step_matches_reference(ctx, rng, backend, sort, keys):
    query = "corner8" if keys == "morton" else "cell27"
    assert_step_matches_reference(random_scene(
        rng, 2000, query, 0.07, 14 if query == "cell27" else 7, backend=backend,
        **{"grid.sort": sort, "grid.keys": keys}))


@pytest.mark.parametrize("sort", ["bitonic", "counting", "incremental"])
def test_variants_follow_the_report_pipeline_for_many_steps(ctx, sort):
    """Every sort and backend gives the report's pipeline's trajectory (same order of
    summation: the sorts agree pair for pair), over steps where particles change cells; so
    does the spatial index on the other backend than the particle passes ([grid] backend),
    each reading what the other wrote."""
    raw = scene_dict(**{"fluid": [{"min": [0.2, 0.3, 0.2], "max": [0.6, 0.7, 0.6],
                                   "spacing": 0.03, "velocity": [0.5, -1.0, 0.3]}],
                        "sph.dt": 1e-3})
    scene = Scene.from_dict(raw)
    with Simulation(scene) as reference:
        reference.step(30)
        want = reference.state()
    for backend, grid in itertools.product(("vertex", "compute"), repeat=2):
        mine = Scene.from_dict({**raw, "backend": backend,
                                "grid": {**raw["grid"], "sort": sort, "backend": grid}})
        assert (mine.backend, mine.grid.backend) == (backend, grid)
        with Simulation(mine) as sim:
            sim.step(30)
            got = sim.state()
            assert type(sim.reorder).__name__.endswith("Compute") == (grid == "compute")
        for key in want:  # the same sums in the same order: the same bits
            np.testing.assert_array_equal(got[key], want[key])


# --------------------------------------------------------------------------- compact marching cubes


def test_compact_capture_grows_past_its_capacity(ctx, rng):
    grid, field, _ = analytic_field("noise", 14, rng)
    want = marching_cubes_reference(field, grid, 0.0)
    mesher = CompactMarchingCubes()
    array = upload_field(field, grid)
    try:
        mesher._allocate(grid, capacity=7)  # far fewer than the noise field's triangles
        assert_same_mesh(mesher.capture(array, grid, 0.0), want, grid.spacing)
        assert mesher.capacity >= want.n_triangles
        cube = cube_indices(as_volume(field[:, 0], grid.samples))
        assert mesher.active_cells == int(np.count_nonzero(triangle_counts()[cube] > 0))
    finally:
        array.release()
        mesher.release()


@pytest.mark.parametrize("samples", [45, 64])
def test_compact_closed_form_over_several_words_equals_reference(ctx, rng, samples):
    """Rows of two words and more, aligned (S = 64) and not (S = 45: a row starts inside a
    word of inside bits), with blobs above a pool resting on the walls (the closed form)."""
    grid, field, _ = analytic_field("blob", samples, rng)
    y = np.linspace(0.0, 1.0, samples)[None, :, None]
    pool = 1.0 / (1.0 + np.exp((y - 0.3) / 0.05))
    field = from_volume(as_volume(field[:, 0], samples) + pool, grid.spacing)
    assert np.any(marching_cubes_reference(field, grid, 0.0).edge_use() == 1)
    want = marching_cubes_reference(field, grid, 0.0, closed=True)
    assert np.all(want.edge_use() == 2)
    got = gpu_marching_cubes(field, grid, 0.0, "compact", closed=True)
    assert_same_mesh(got, want, grid.spacing)
    # phi alone: the gradient next to the walls by differences of the raw samples, then closed
    got = gpu_marching_cubes(field[:, 0], grid, 0.0, "compact", closed=True)
    assert_same_mesh(got, marching_cubes_reference(field[:, 0], grid, 0.0, closed=True),
                     grid.spacing)


def test_compact_draw_matches_classic_image(ctx, rng):
    grid, field, _ = analytic_field("torus", 30, rng)
    array = upload_field(field, grid)
    images = []
    for method in ("classic", "compact"):
        mesher = make_mesher(method)
        frame = Frame((96, 72))
        draw_surface(mesher, array, grid, 0.0, frame)
        images.append(frame.image().astype(int))
        frame.release()
        mesher.release()
    array.release()
    background = np.all(images[0] == images[0][0, 0], axis=-1)
    assert 0.01 < 1 - background.mean() < 0.95, "the torus should cover part of the frame"
    differing = np.any(np.abs(images[0] - images[1]) > 2, axis=-1)
    assert differing.mean() < 0.002  # the same triangles, drawn in another order


# --------------------------------------------------------------------------- field reuse


def surface_sim(rng, reuse=0.0, samples=20, backend="vertex", grid=None):
    """A settled half (at rest) and a moving half: particles in two boxes, the second thrown.
    ``grid``: (cells, query) instead of 10^3 cells and cell27."""
    cells, query = grid or (10, "cell27")
    raw = scene_dict(**{"surface.samples": samples, "surface.reuse": reuse,
                        "grid.cells": cells, "grid.query": query,
                        "backend": backend, "sph.gravity": [0.0, 0.0, 0.0], "sph.dt": 1e-3,
                        "fluid": [{"min": [0.05, 0.05, 0.05], "max": [0.45, 0.45, 0.45],
                                   "spacing": 0.04},
                                  {"min": [0.55, 0.55, 0.55], "max": [0.95, 0.95, 0.95],
                                   "spacing": 0.04, "velocity": [-0.5, 0.2, 0.1]}]})
    return Simulation(Scene.from_dict(raw))


def run_surface_steps(sim, stages, steps):
    """Step by hand so that every field stage sees the same particles, index and densities;
    the simulation is left in the state of the last fields."""
    grid = sim.gpu.grid
    outs = [GpuArray(grid.n, 4) for _ in stages]
    history = []
    for k in range(steps):
        if k:
            sim.integrate()
        sim.bin()
        sim.update_density()
        for stage, out in zip(stages, outs, strict=True):
            stage.run(dataclasses.replace(sim.gpu, field=out))
        history.append([out.read().copy() for out in outs])
    for out in outs:
        out.release()
    return history


#: Field reuse's two forms: vertex passes with the rasteriser's scatter (WebGL2's) and
#: compute kernels over GPU-built lists; each with the full field of its own backend.
REUSE_FORMS = {"vertex": (FieldReuseVertex, Field), "compute": (FieldReuse, FieldCompute)}


@pytest.mark.parametrize("form", REUSE_FORMS)
def test_field_reuse_eps_zero_is_the_full_field_exactly(ctx, rng, form):
    reuse_class, full_class = REUSE_FORMS[form]
    with surface_sim(rng) as sim:
        defines = kernels.shader_defines(sim.scene)
        reuse = reuse_class(sim.scene, defines, eps=0.0)
        full = full_class(sim.scene, defines)
        history = run_surface_steps(sim, [reuse, full], 4)
        for got, want in history:
            np.testing.assert_array_equal(got, want)
        assert 0 < reuse.updated < sim.gpu.grid.n  # the resting half was not recomputed
        state = sim.local_state()
        ref = field_reference(sim.scene, state["position"], state["density"][:, 0],
                              sim.gpu.grid.samples)
        np.testing.assert_allclose(history[-1][1], ref, rtol=1e-4, atol=1e-4 * np.abs(ref).max())
        reuse.release()


def by_particle_id(sim):
    """Positions and densities by particle id (the reference keeps its references by id)."""
    state = sim.local_state()
    ids = sim.gpu.ids.front.read().reshape(-1)
    order = np.empty_like(ids)
    order[ids] = np.arange(len(ids))
    return state["position"][order], state["density"][order, 0]


#: Grids of the reference test: (cells, query), samples per axis.  Cells of 10^3 (a one-row
#: scatter); one, two and three cells along an axis (a cell's reach spans the grid); a
#: non-cubic grid of 2184 cells (a scatter of two rows) under the corner8 query, its samples
#: never on a corner8 query's boundary (x / cell + 1/2 an integer, where float32 and float64
#: may pick different cells).
REUSE_GRIDS = [((10, "cell27"), 20), ((10, "cell27"), 23), (([3, 2, 1], "cell27"), 17),
               (([14, 13, 12], "corner8"), 22)]


@pytest.mark.parametrize("form", REUSE_FORMS)
@pytest.mark.parametrize(("grid", "samples"), REUSE_GRIDS)
def test_field_reuse_follows_its_float64_reference(ctx, rng, form, grid, samples):
    """Fresh random motion each evaluation (some particles past eps, most below it, a few
    teleported across the domain, one onto the domain's last corner): the samples the float64
    reference recomputes take the full field of the present state, bit for bit as the full
    pass of the same backend computes it, and every other sample keeps exactly its previous
    value; the vertex form marks exactly the cells the reference marks."""
    reuse_class, full_class = REUSE_FORMS[form]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", QueryCoverageWarning)  # cells finer than h
        sim = surface_sim(rng, samples=samples, grid=grid)
    with sim:
        defines = kernels.shader_defines(sim.scene)
        h = sim.scene.sph.smoothing_length
        eps = 0.02 * h
        reuse = reuse_class(sim.scene, defines, eps=eps)
        full = full_class(sim.scene, defines)
        grid = sim.gpu.grid
        outs = [GpuArray(grid.n, 4) for _ in range(2)]
        extent = np.asarray(sim.scene.domain.extent)
        reference = previous = None
        recomputed = []
        try:
            for k in range(5):
                if k:  # fresh motion: half the particles by less than eps, the rest more
                    pos = sim.gpu.position.front.read().copy()
                    step = rng.normal(size=(sim.n, 3))
                    step *= (eps * rng.choice([0.3, 3.0], size=sim.n)
                             / np.linalg.norm(step, axis=1))[:, None]
                    pos[:, :3] = np.clip(pos[:, :3] + step, 0.0, extent)
                    far = rng.choice(sim.n, size=3, replace=False)
                    pos[far[:2], :3] = rng.uniform(0.0, 1.0, size=(2, 3)) * extent
                    pos[far[2], :3] = extent
                    sim.gpu.position.front.upload(pos)
                sim.bin()
                sim.update_density()
                for stage, out in zip((reuse, full), outs, strict=True):
                    stage.run(dataclasses.replace(sim.gpu, field=out))
                got, full_now = outs[0].read(), outs[1].read()
                positions, density = by_particle_id(sim)
                want, reference, marked, reached = field_reuse_reference(
                    sim.scene, samples, previous, positions, density, reference, eps)
                np.testing.assert_array_equal(got[reached], full_now[reached])
                np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4 * np.abs(want).max())
                if k:  # (the first evaluation is the full field: the compute form computes
                    # only the samples a particle reaches, the rest being zero either way)
                    np.testing.assert_array_equal(got[~reached], previous[~reached])
                    if form == "vertex":
                        np.testing.assert_array_equal(reuse.marked(), marked)
                    assert reuse.updated == reached.sum()
                recomputed.append(int(reached.sum()))
                previous = got.astype(np.float64)
        finally:
            for out in outs:
                out.release()
            reuse.release()
        # the motion reached some samples and left others: neither branch went untested
        # (except in a grid of one or two cells, where every change reaches every sample)
        few = min(sim.scene.grid.cells) < 3
        assert all(0 < r < grid.n or (few and r == grid.n) for r in recomputed[1:])


def test_reuse_reach_covers_one_cell_either_side_and_the_margin():
    """A lone marked cell reaches the samples within one cell and 1 % of it, clipped at the
    grid's edge; none marked reaches none."""
    from fluidbench.stages.field import SampleGrid

    spec = GridSpec((6, 5, 4), (0.25, 0.3, 0.375))
    grid = SampleGrid.from_bounds((0, 0, 0), (1.5, 1.5, 1.5), 31)
    marked = np.zeros(120, dtype=bool)
    assert not reuse_reach(spec, grid, marked).any()
    for c in [(0, 0, 0), (2, 3, 1), (5, 4, 3)]:
        marked[:] = False
        marked[c[0] + 6 * (c[1] + 5 * c[2])] = True
        u = grid.local_points() / np.asarray(spec.cell_size)
        want = np.all((u >= np.asarray(c) - 1.01) & (u <= np.asarray(c) + 2.01), axis=1)
        np.testing.assert_array_equal(reuse_reach(spec, grid, marked), want)
        assert want.any() and not want.all()


@pytest.mark.parametrize("form", REUSE_FORMS)
def test_field_reuse_error_is_bounded_by_eps(ctx, rng, form):
    reuse_class, full_class = REUSE_FORMS[form]
    with surface_sim(rng) as sim:
        defines = kernels.shader_defines(sim.scene)
        h = sim.scene.sph.smoothing_length
        stages = [reuse_class(sim.scene, defines, eps=eps) for eps in (1e-4, 1e-3)]
        history = run_surface_steps(sim, [*stages, full_class(sim.scene, defines)], 6)
        errors = [max(np.abs(step[k][:, 0] - step[-1][:, 0]).max() for step in history)
                  for k in range(len(stages))]
        phi_scale = np.abs(history[-1][-1][:, 0]).max()
        # a particle moved by d changes phi near it by about |grad W| d: W ~ 1/(rho h^3), so
        # the error is below a few eps/h of the field's scale
        change = np.abs(history[-1][-1][:, 0] - history[0][-1][:, 0]).max()
        for eps, error in zip((1e-4, 1e-3), errors, strict=True):
            assert error <= 10 * eps / h * phi_scale
        assert errors[0] < 0.1 * change  # the moving half was followed, not frozen
        assert stages[1].updated <= stages[0].updated
        for stage in stages:
            stage.release()


@pytest.mark.parametrize("backend", ["vertex", "compute"])
def test_field_reuse_in_the_simulation_and_teleport(ctx, rng, backend):
    with surface_sim(rng, reuse=1e-3, backend=backend) as sim:
        want = FieldReuseVertex if backend == "vertex" else FieldReuse
        assert type(sim.surface.field_stage) is want
        sim.prepare()
        first = sim.surface.field_stage.updated
        assert first > 0
        sim.prepare()  # nothing moved since: nothing to recompute
        assert sim.surface.field_stage.updated == 0
        # every particle teleports: the whole reachable field is recomputed, the rest is zero
        pos = sim.gpu.position.front.read().copy()
        pos[:, :3] = rng.uniform(0.0, 1.0, size=(sim.n, 3))
        sim.gpu.position.front.upload(pos)
        sim.prepare()
        state = sim.local_state()
        ref = field_reference(sim.scene, state["position"], state["density"][:, 0],
                              sim.gpu.grid.samples)
        got = sim.gpu.field.read()
        np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-4 * np.abs(ref).max())


def test_field_reuse_in_vertex_passes_keeps_phi_alone_and_one_particle(ctx, rng):
    """normals = "differences" (the field is phi alone) with a single particle: the
    evaluation after it moves past eps is the full field of its new place, exactly."""
    raw = scene_dict(**{"surface.samples": 16, "surface.normals": "differences",
                        "sph.gravity": [0.0, 0.0, 0.0],
                        "fluid": [{"min": [0.5, 0.5, 0.5], "max": [0.54, 0.54, 0.54],
                                   "spacing": 0.04}]})
    with Simulation(Scene.from_dict(raw)) as sim:
        assert sim.n == 1
        defines = kernels.shader_defines(sim.scene)
        reuse, full = FieldReuseVertex(sim.scene, defines, eps=1e-3), Field(sim.scene, defines)
        grid = sim.gpu.grid
        outs = [GpuArray(grid.n, 1) for _ in range(2)]
        try:
            for move in (0.0, 0.0005, 0.05):
                pos = sim.gpu.position.front.read().copy()
                pos[0, 0] += move
                sim.gpu.position.front.upload(pos)
                sim.bin()
                sim.update_density()
                before = outs[0].read().copy()
                for stage, out in zip((reuse, full), outs, strict=True):
                    stage.run(dataclasses.replace(sim.gpu, field=out))
                got = outs[0].read()
                if move == 0.0005:  # below eps: nothing recomputed, the old field kept
                    np.testing.assert_array_equal(got, before)
                    assert reuse.updated == 0
                else:
                    np.testing.assert_array_equal(got, outs[1].read())
                    assert 0 < reuse.updated
        finally:
            for out in outs:
                out.release()
            reuse.release()


def test_compute_backend_surface_matches_vertex(ctx, rng):
    fields = []
    for backend in ("vertex", "compute"):
        with surface_sim(rng, backend=backend) as sim:
            stage = FieldCompute if backend == "compute" else Field
            assert type(sim.surface.field_stage) is stage
            sim.prepare()
            fields.append(sim.gpu.field.read().copy())
    # the same sums in the same order on both backends: the same bits
    np.testing.assert_array_equal(fields[1], fields[0])


def test_compute_backend_with_adaptive_dt_follows_the_vertex_backend(ctx):
    """dt = "cfl": the compute force pass reads the GPU-chosen dt from the step clock."""
    raw = scene_dict(**{"sph.dt": "cfl", "fluid": [{"min": [0.2, 0.3, 0.2],
                                                    "max": [0.6, 0.7, 0.6], "spacing": 0.04,
                                                    "velocity": [0.5, -1.0, 0.3]}]})
    states, times = [], []
    for backend in ("vertex", "compute"):
        sim = Simulation(Scene.from_dict({**raw, "backend": backend}))
        sim.step(20)
        states.append(sim.state())
        times.append(sim.time)
        sim.release()
    assert times[0] > 0 and abs(times[1] - times[0]) <= 1e-6 * times[0]
    np.testing.assert_allclose(states[1]["position"], states[0]["position"], rtol=0, atol=1e-5)
