"""The accuracy metrics (fluidbench.accuracy) against independent answers."""

import math

import numpy as np
import pytest
from conftest import scene_dict
from scipy.spatial import cKDTree

from fluidbench import accuracy
from fluidbench.scene import Scene


def random_scene(rng, n=1500, **overrides):
    raw = scene_dict(**{"fluid": None, **overrides})
    raw["particles"] = [{"position": rng.uniform(0.0, 1.0, (n, 3)).tolist(), "spacing": 0.05,
                         "velocity": rng.normal(0.0, 0.5, (n, 3)).tolist()}]
    return Scene.from_dict(raw)


def test_full_coverage_query_has_recall_one(rng):
    scene = random_scene(rng)  # cell27, cell = h
    acc = accuracy.neighbour_accuracy(scene)
    assert acc.recall == 1.0 and acc.density_error_max == pytest.approx(0.0, abs=1e-12)


@pytest.mark.filterwarnings("ignore::fluidbench.scene.QueryCoverageWarning")
def test_corner8_recall_matches_brute_force(rng):
    scene = random_scene(rng, **{"grid.query": "corner8"})  # cell = h: sees only h/2
    local = scene.positions - scene.domain.lo
    true = 2 * len(cKDTree(local).query_pairs(0.1 * (1 - 1e-9)))
    from fluidbench.stages.density import neighbour_pairs

    i, j = neighbour_pairs(scene, local)
    found = np.count_nonzero(i != j)
    acc = accuracy.neighbour_accuracy(scene)
    assert acc.recall == pytest.approx(found / true, rel=1e-12)
    assert 0.3 < acc.recall < 1.0 and acc.density_error_mean > 0.0


def test_neighbour_sweep_recall_falls_with_c(rng):
    scene = random_scene(rng, n=800)
    rows = accuracy.neighbour_sweep(scene, [5, 10, 20])
    by = {(r.query, r.cells[0]): r.recall for r in rows}
    assert by[("cell27", 5)] == by[("cell27", 10)] == 1.0 == by[("corner8", 5)]
    assert by[("corner8", 20)] < by[("corner8", 10)] < 1.0
    assert by[("cell27", 20)] < 1.0


def test_stage_error_is_float32_small(ctx, rng):
    scene = random_scene(rng, n=1000)
    err = accuracy.stage_error(scene)
    assert 0.0 <= err.density < 1e-4 and 0.0 <= err.force < 1e-3


@pytest.mark.filterwarnings("ignore::fluidbench.scene.QueryCoverageWarning")
def test_stage_error_against_exact_shows_the_query(ctx, rng):
    scene = random_scene(rng, n=1000, **{"grid.query": "corner8"})
    assert accuracy.stage_error(scene, exact=True).density > 100 * accuracy.stage_error(
        scene).density


def test_time_step_divergence_shrinks_with_dt(ctx):
    scene = Scene.from_dict(scene_dict(**{"sph.dt": 1e-3}))
    coarse = accuracy.time_step_divergence(scene, time=0.04, refine=4)
    finer = accuracy.time_step_divergence(scene.with_values({"sph.dt": 5e-4}), 0.04, refine=4)
    assert coarse.time == pytest.approx(0.04)
    assert 0.0 < finer.rms < coarse.rms


def test_hydrostatic_metric_on_exact_and_wrong_pressure():
    scene = Scene.load("column")
    pos = scene.positions
    surface = pos[:, 1].max() + 0.5 * scene.spacing
    exact = scene.sph.rest_density * 9.81 * (surface - pos[:, 1])
    good = accuracy.hydrostatic_error(scene, pos, exact)
    assert good.slope_ratio == pytest.approx(1.0, rel=1e-9)
    assert good.error == pytest.approx(0.0, abs=1e-12)
    assert accuracy.hydrostatic_error(scene, pos, 1.1 * exact).slope_ratio == pytest.approx(1.1)


def test_martin_moyce_data_from_the_package():
    mm = accuracy.martin_moyce()
    assert len(mm["T"]) == 25 and set(mm["a_in"]) == {1.125, 2.25}
    for a in (1.125, 2.25):
        series = mm["a_in"] == a
        assert np.all(np.diff(mm["T"][series]) > 0) and np.all(np.diff(mm["Z"][series]) > 0)


def test_surge_front_against_its_own_data_and_the_bound():
    scene = Scene.load("dam-break")
    a, g, height = 0.4, 9.81, 0.8
    mm = accuracy.martin_moyce()
    series = mm["a_in"] == 2.25
    times = mm["T"][series] / math.sqrt(2 * g / a)
    front = accuracy.surge_front(scene, times, mm["Z"][series] * a)
    assert front.a == pytest.approx(a) and front.height == pytest.approx(height)
    assert len(front.mm_T) > 0 and np.all(front.mm_Z * a < 1.0)  # before the far wall
    # the other series lies close to this one: a small but non-zero disagreement
    assert 0.0 < front.mean_abs_error < 0.3
    t = np.linspace(0.0, 0.1, 11)
    bound = accuracy.surge_front(scene, t, a + 2 * math.sqrt(g * height) * t)
    assert bound.shallow_water_ratio == pytest.approx(1.0)


def test_dam_break_front_against_martin_moyce_and_the_bound(ctx):
    """The simulated front (N = 2000, every neighbour) stays within the shallow-water bound
    and near the experiment.  Measured: it leads the data (mean abs dZ 0.15-0.22 for
    N = 1.5K-16K), as inviscid SPH fronts without a gate or floor friction do."""
    scene = Scene.load("dam-break").scaled(2000).with_values({"grid.query": "cell27"})
    front = accuracy.run_surge_front(scene, 0.3, samples=30)
    assert len(front.mm_T) >= 4  # the data up to the far wall were reached
    assert 0.0 < front.shallow_water_ratio < 1.0
    assert front.mean_abs_error < 0.3
    before_wall = front.Z < (scene.domain.extent[0] - scene.sph.smoothing_length) / front.a
    assert np.all(np.diff(front.Z[before_wall]) >= -1e-6)  # the front never retreats


def test_settled_column_is_hydrostatic(ctx):
    """The column, settled by dynamic relaxation (the labelled option: velocities zeroed
    every 50 steps) and held 0.2 s, carries rho0 g depth: its time-averaged pressure rises
    with depth at 1.00 x rho0 g (measured: 1.003, mean error 0.55 % of rho0 g H, mean speed
    4e-5 m/s), and the column is still.  Before the still-water physics (the scene's kernel
    and walls) it stood at 1.15-1.2 x, and Müller's pressure term at 2.2 x.  Run on the
    compute backend, the same physics to float32 rounding in 37 s instead of the vertex
    passes' 94 s here (3000 steps of 2500 particles: the passes' overhead dominates)."""
    column = accuracy.settle_column(Scene.load("column").with_values({"backend": "compute"}))
    assert 0.95 < column.hydrostatic.slope_ratio < 1.05
    assert column.hydrostatic.error < 0.05
    assert column.speed < 0.01
    assert np.all(np.diff(column.pressure_head) > 0)  # pressure grows with depth
    # the deepest bin carries about the whole column
    assert column.pressure_head[-1] == pytest.approx(column.depth[-1], rel=0.25)


def test_sphere_surface_error_converges(ctx):
    coarse, fine = (accuracy.sphere_surface_error(s) for s in (12, 24))
    for metric in ("area", "volume", "hausdorff"):
        assert 0.0 < getattr(fine, metric) < getattr(coarse, metric)
    assert fine.area < 0.02 and fine.volume < 0.03 and fine.hausdorff < 0.1


def test_mesh_distance_of_shifted_meshes(ctx):
    from fluidbench.stages.mesh import Mesh

    tri = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    faces = np.array([[0, 1, 2]])
    a = Mesh(tri, tri, faces, np.arange(3))
    b = Mesh(tri + [0.0, 0.0, 0.25], tri, faces, np.arange(3))
    assert accuracy.mesh_distance(a, a) == 0.0
    assert accuracy.mesh_distance(a, b) == pytest.approx(0.25)


def test_simulation_surface_distance_is_zero_at_equal_s(ctx):
    scene = Scene.from_dict(scene_dict())
    local = scene.positions - scene.domain.lo
    from fluidbench.stages.density import density_reference

    rho, _ = density_reference(scene, local)
    assert accuracy.simulation_surface_distance(scene, local, rho, 20, 20) < 1e-5
    assert 0.0 < accuracy.simulation_surface_distance(scene, local, rho, 12, 24) < 1.0


def test_pareto_front_and_budget_choice():
    import pandas as pd

    from fluidbench.bench import speed_accuracy as sa

    table = pd.DataFrame({"cost": [1.0, 2.0, 3.0, 4.0], "recall": [0.5, 0.9, 0.8, 1.0],
                          "density_error": [0.1, 0.01, 0.02, 0.0]})
    assert list(sa.pareto(table, "recall").index) == [0, 1, 3]  # 2 is slower and worse than 1
    assert list(sa.pareto(table, "density_error").index) == [0, 1, 3]
    assert sa.fastest_within(table, {"recall": 0.85, "density_error": 0.05}).name == 1
    assert sa.fastest_within(table, {"recall": 1.01}) is None


def test_speed_is_cost_per_simulated_second():
    import pandas as pd

    from fluidbench.bench import speed_accuracy as sa

    # the same frame time at three times the dt is three times cheaper per simulated second
    rows = []
    for point, dt in (("a", 1e-4), ("b", 3e-4)):
        for repeat in range(3):
            rows.append({"device": "d", "variant": "report", "point": point, "repeat": repeat,
                         "stage": "frame", "ms": 10.0, "N": 8, "C": 0, "S": 16,
                         "query": "cell27", "dt": dt, "recall": 1.0})
    table = sa.points(pd.DataFrame(rows)).set_index("point")
    assert table.loc["a", "cost"] == pytest.approx(100.0)
    assert table.loc["b", "cost"] == pytest.approx(100.0 / 3)


def test_speed_accuracy_point_measures_every_metric(ctx):
    from fluidbench.bench import speed_accuracy as sa
    from fluidbench.pipeline import Simulation

    scene = Scene.load("dam-break").scaled(300).with_values({"surface.samples": 12})
    sim = Simulation(scene)
    sim.step(3)
    errors = sa.errors(scene, sim.state())
    sim.release()
    assert set(errors) == set(sa.METRICS)
    assert 0.0 < errors["recall"] <= 1.0 and all(np.isfinite(list(errors.values())))


def test_speed_accuracy_points_differing_in_s_share_their_physics_errors(ctx, monkeypatch):
    """Two S reach the same state bit for bit (the surface never touches the particles), so
    the surface-free metrics run once; another state, or other physics, runs them again."""
    from fluidbench import accuracy
    from fluidbench.bench import speed_accuracy as sa
    from fluidbench.pipeline import Simulation

    monkeypatch.setattr(sa, "_PHYSICS_ERRORS", {})
    monkeypatch.setattr(sa, "DT_STEPS", 2)  # the sharing, not the metric, is under test
    runs = []
    divergence = accuracy.time_step_divergence
    monkeypatch.setattr(accuracy, "time_step_divergence",
                        lambda *a, **k: runs.append(1) or divergence(*a, **k))
    base = Scene.load("dam-break").scaled(300).without_surface()
    states, results = [], []
    for samples in (10, 14):
        scene = base.with_values({"surface.samples": samples})
        sim = Simulation(scene)
        sim.step(4)
        states.append(sim.state())
        sim.release()
        results.append(sa.errors(scene, states[-1]))
    np.testing.assert_array_equal(states[0]["position"], states[1]["position"])
    assert len(runs) == 1
    assert results[0]["dt_error"] == results[1]["dt_error"]
    assert results[0]["surface_error"] != results[1]["surface_error"]
    moved = {**states[0], "position": states[0]["position"] * np.float32(1.0001)}
    sa.errors(base, moved)
    assert len(runs) == 2
    sa.errors(base.with_values({"sph.viscosity": 0.5}), states[0])
    assert len(runs) == 3
