"""pytest-benchmark benchmarks of the surface half: the scalar field at S = 32, 64, 128, both
marching-cubes forms on the same fields (triangle counts in extra_info), and
``skimage.measure.marching_cubes`` on the same fields read back, for comparison
(``pytest tests/benchmarks/test_bench_surface.py --benchmark-only``).

The field is that of ``drop`` after a few steps.  Marching cubes is timed as the report runs it:
drawn with the rasteriser into the scene camera's 640x480 frame, ``ctx.finish()`` included.
"""

import numpy as np
import pytest

from fluidbench import gl
from fluidbench.pipeline import Simulation
from fluidbench.registry import MESH_METHODS
from fluidbench.registry import mesher as make_mesher
from fluidbench.scene import Scene

SAMPLES = [32, 64, 128]


@pytest.fixture(scope="module", params=SAMPLES, ids=lambda s: f"S{s}")
def drop(request):
    scene = Scene.load("drop").with_values({"surface.samples": request.param})
    sim = Simulation(scene)
    sim.surface.every = 0
    sim.step(5)
    sim.prepare()
    yield sim
    sim.release()


def _info(benchmark, sim, **extra):
    grid = sim.gpu.grid
    benchmark.extra_info.update({"S": grid.samples, "N": sim.n, "scene": sim.scene.name,
                                 "renderer": gl.renderer(), "clock": "wall", **extra})


def test_field(benchmark, ctx, drop):
    surface = drop.surface

    def run():
        surface.run_field(drop.gpu)
        gl.context().finish()

    _info(benchmark, drop, stage="field", variant="full", samples=drop.gpu.grid.n)
    benchmark.pedantic(run, setup=gl.context().finish, rounds=3, warmup_rounds=1)


@pytest.mark.parametrize("method", sorted(MESH_METHODS))
def test_marching_cubes(benchmark, ctx, drop, method):
    surface, gpu = drop.surface, drop.gpu
    mesher = make_mesher(method, closed=True)
    frame, view = surface.renderer.frame, surface.renderer.view
    triangles = mesher.capture(gpu.field, gpu.grid, surface.iso).n_triangles

    def run():
        mesher.draw(gpu.field, gpu.grid, surface.iso, frame, view)
        gl.context().finish()

    _info(benchmark, drop, stage="mesh", variant=method, triangles=triangles,
          cells=gpu.grid.cells, frame="x".join(map(str, frame.size)))
    try:
        benchmark.pedantic(run, setup=gl.context().finish, rounds=3, warmup_rounds=1)
    finally:
        mesher.release()


@pytest.mark.parametrize("method", ["lorensen", "lewiner"])
def test_skimage_marching_cubes(benchmark, drop, method):
    from skimage.measure import marching_cubes

    values = drop.field()
    spacing = tuple(drop.gpu.grid.spacing)
    result = {}

    def run():
        result["faces"] = marching_cubes(values, drop.surface.iso, spacing=spacing,
                                         method=method)[1]

    _info(benchmark, drop, stage="mesh", variant=f"skimage-{method}", clock="wall (CPU)")
    benchmark.pedantic(run, rounds=3, warmup_rounds=1)
    benchmark.extra_info["triangles"] = int(len(result["faces"]))
    assert np.asarray(result["faces"]).shape[1] == 3
