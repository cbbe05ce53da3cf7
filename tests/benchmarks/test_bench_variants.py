"""pytest-benchmark benchmarks of the variants beyond the report beside the report's methods,
measured side by side in one run
(``pytest tests/benchmarks/test_bench_variants.py --benchmark-only``).

Sorts on random keys (nothing to exploit) and on a coherent dam-break step (what the
incremental sort is for); whole 64K dam-break steps for every sort on both backends; the three
marching-cubes forms; the field in full and with reuse.  Each round gets fresh inputs: new
random keys, or the next step of the simulation.
"""

import warnings

import numpy as np
import pytest

from fluidbench import gl, kernels
from fluidbench.bench.workloads import SortWorkload
from fluidbench.pipeline import Simulation, variant_name
from fluidbench.registry import mesher as make_mesher
from fluidbench.scene import QueryCoverageWarning, Scene
from fluidbench.stages.field import FieldReuse, SampleGrid
from fluidbench.stages.mesh import draw_surface, upload_field
from fluidbench.stages.render import Frame

SORTS = [("bitonic", "vertex"), ("bitonic", "compute"), ("counting", "vertex"),
         ("incremental", "vertex")]
STEPS = [(sort, backend) for backend in ("vertex", "compute")
         for sort in ("bitonic", "counting", "incremental")]


def dam_break(n, **values):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", QueryCoverageWarning)
        scene = Scene.load("dam-break").scaled(n).with_values(values)
    sim = Simulation(scene)
    if sim.surface is not None:
        sim.surface.every = 0  # the particle step alone
    return sim


def finish():
    gl.context().finish()


@pytest.mark.parametrize("sort, backend", [s for s in SORTS if s[0] != "incremental"])
@pytest.mark.parametrize("n", [1 << 16, 1 << 18])
def test_sort_random_keys(benchmark, ctx, sort, backend, n):
    workload = SortWorkload({"N": n, "C": 32}, sort, backend)

    def setup():
        workload.setup()
        finish()

    def run():
        workload.sorter.run(workload.state)
        finish()

    benchmark.extra_info.update({"variant": variant_name(sort, backend), "N": n, "keys": "random"})
    try:
        benchmark.pedantic(run, setup=setup, rounds=5, warmup_rounds=1)
        benchmark.extra_info["passes"] = workload.sorter.passes
    finally:
        workload.close()


@pytest.mark.parametrize("sort, backend", SORTS)
@pytest.mark.parametrize("n", [1 << 16, 1 << 18])
def test_sort_coherent_dam_break_step(benchmark, ctx, sort, backend, n):
    """The sort of one dam-break step at the scene's dt: keys computed in the order of the
    last sort, as the pipeline hands them over."""
    sim = dam_break(n, **{"grid.sort": sort, "backend": backend})
    sim.step(2)

    def setup():
        sim.step(1)
        sim.cell_keys.run(sim.gpu)
        finish()

    def run():
        sim.sorter.run(sim.gpu)
        finish()

    benchmark.extra_info.update({"variant": variant_name(sort, backend), "N": sim.n,
                                 "keys": "coherent dam-break step"})
    try:
        benchmark.pedantic(run, setup=setup, rounds=5, warmup_rounds=1)
        benchmark.extra_info["passes"] = sim.sorter.passes
    finally:
        sim.release()


@pytest.mark.parametrize("sort, backend", STEPS)
def test_dam_break_step_64k(benchmark, ctx, sort, backend):
    sim = dam_break(1 << 16, **{"grid.sort": sort, "backend": backend})
    sim.step(2)

    def run():
        sim.step(1)
        finish()

    benchmark.extra_info.update({"variant": variant_name(sort, backend), "N": sim.n})
    try:
        benchmark.pedantic(run, rounds=5, warmup_rounds=1)
        benchmark.extra_info["stages_ms"] = sim.timings
    finally:
        sim.release()


@pytest.mark.parametrize("method", ["classic", "geometry", "compact"])
@pytest.mark.parametrize("samples", [64, 128])
def test_marching_cubes_forms(benchmark, ctx, method, samples):
    """Each form draws the same sphere-and-noise field into the same frame."""
    grid = SampleGrid.from_bounds((0, 0, 0), (1, 1, 1), samples)
    points = grid.local_points()
    rng = np.random.default_rng(1)
    values = 0.35 - np.linalg.norm(points - 0.5, axis=1) + 0.02 * rng.standard_normal(grid.n)
    field = np.zeros((grid.n, 4))
    field[:, 0] = values
    array = upload_field(field, grid)
    mesher = make_mesher(method)
    frame = Frame((640, 480))

    def run():
        draw_surface(mesher, array, grid, 0.0, frame)
        finish()

    benchmark.extra_info.update({"variant": method, "S": samples})
    try:
        benchmark.pedantic(run, rounds=5, warmup_rounds=1)
        benchmark.extra_info["triangles"] = mesher.capture(array, grid, 0.0).n_triangles
    finally:
        frame.release()
        mesher.release()
        array.release()


@pytest.mark.parametrize("eps_h", [None, 0.0, 0.01])
def test_field_reuse_drop(benchmark, ctx, eps_h):
    """The field of the 64K drop (a pool at rest) at S = 64, in full or with reuse at eps_h * h;
    each round is the field of the next step."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", QueryCoverageWarning)
        scene = Scene.load("drop").scaled(1 << 16).with_values({"surface.samples": 64})
    sim = Simulation(scene)
    sim.surface.every = 0
    stage = sim.surface.field_stage if eps_h is None else FieldReuse(
        scene, kernels.shader_defines(scene), eps=eps_h * scene.sph.smoothing_length)

    def setup():
        sim.step(1)
        sim.bin()
        sim.update_density()
        finish()

    def run():
        stage.run(sim.gpu)
        finish()

    benchmark.extra_info.update({"variant": "full" if eps_h is None else "reuse",
                                 "eps_h": eps_h, "N": sim.n, "S": 64})
    try:
        benchmark.pedantic(run, setup=setup, rounds=5, warmup_rounds=1)
        if isinstance(stage, FieldReuse):
            benchmark.extra_info["updated"] = stage.updated
    finally:
        sim.release()
