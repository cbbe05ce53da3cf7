"""The CFL check wherever results leave the GPU: no state, field, mesh, frame or benchmark
time of a run that broke the bound, and no wall that hides a jump."""

import re

import numpy as np
import pytest
from conftest import scene_dict, write_toml

from fluidbench import accuracy, kernels
from fluidbench.bench import catalog, experiment, harness, results, workloads
from fluidbench.cli import main
from fluidbench.errors import DivergedError, PointError, SceneError
from fluidbench.pipeline import Simulation
from fluidbench.scene import Scene

H, C = 0.1, 20.0
#: a step a fluid at rest allows (half the CFL bound) under a gravity that breaks it in the
#: first step: 1e5 m/s^2 for 1e-3 s is 100 m/s, where the bound resolves 20 m/s
DIVERGING = {"sph.dt": 0.5 * kernels.cfl_dt(H, C, 0.0), "sph.gravity": [0.0, -1e5, 0.0]}


def surface_scene(tmp_path, **overrides):
    raw = scene_dict(**{**DIVERGING, **overrides})
    raw["surface"] = {"samples": 16, "iso": 0.5, "method": "classic"}
    return write_toml(tmp_path / "fast.toml", raw)


@pytest.mark.parametrize("command, out", [
    (["field", "--steps", "3"], "f.npy"),
    (["mesh", "--steps", "3"], "m.ply"),
])
def test_surface_commands_refuse_a_diverged_run(tmp_path, capsys, command, out):
    scene = surface_scene(tmp_path)
    code = main([command[0], str(scene), *command[1:], "--out", str(tmp_path / out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "diverged at step 1" in err[0]
    assert not (tmp_path / out).exists()
    assert not list(tmp_path.glob(".*part"))


def test_render_writes_no_frame_of_a_diverged_run(tmp_path, capsys):
    scene = surface_scene(tmp_path)
    frames = tmp_path / "frames"
    code = main(["render", str(scene), "--steps", "15", "--every", "5", "--out", str(frames),
                 "--size", "64x48"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and "diverged at step 1" in err[-1]
    # the state before the first step is the only one the bound held for
    assert sorted(p.name for p in frames.iterdir()) == ["frame_000000.png"]


@pytest.mark.parametrize("backend", ["vertex", "compute"])
def test_a_wall_cannot_hide_a_jump(backend):
    """A particle driven through a wall in one step is put back on it with its normal velocity
    gone; the step check still sees the speed it had."""
    raw = scene_dict(**{"fluid": None, "backend": backend, "sph.gravity": [1e5, 0.0, 0.0],
                        "sph.dt": 0.5 * kernels.cfl_dt(H, C, 0.0)})
    raw["particles"] = [{"position": [[0.95, 0.5, 0.5]], "spacing": 0.05}]
    with Simulation(Scene.from_dict(raw)) as sim:
        sim.step(1)
        with pytest.raises(DivergedError, match="diverged at step 1: max speed 100"):
            sim.state()
        # what it would have handed out: the particle at rest on the wall
        v = sim.gpu.velocity.front.read()
        assert v[0, 0] == 0.0 and v[0, 3] == pytest.approx(100.0, rel=1e-5)


def test_a_starting_speed_the_step_cannot_resolve_is_refused():
    raw = scene_dict(**{"fluid": None})
    raw["particles"] = [{"position": [[0.05, 0.5, 0.5]], "velocity": [[1e4, 0.0, 0.0]],
                         "spacing": 0.05}]
    with pytest.raises(SceneError, match=r"particles\[0\]\.velocity: \|v\| = 1e\+04 m/s "
                                         r"exceeds what sph\.dt"):
        Scene.from_dict(raw)


def test_a_benchmark_point_past_the_bound_writes_a_row_without_a_time(tmp_path, monkeypatch,
                                                                       ctx):
    """Fewer steps than the simulation checks by itself (16): the harness checks anyway."""
    family = catalog.FAMILIES["update"]
    monkeypatch.setitem(family.variants, "heavy", lambda params: workloads.SimulationWorkload(
        params, {"sph.gravity": [0.0, -1e6, 0.0]}))
    raw = {"name": "heavy", "title": "t", "claim": "c", "workload": "update",
           "variants": ["vertex", "heavy"], "stages": ["sort", "density"],
           "parameters": {"scene": "column", "query": "cell27", "C": 0},
           "profiles": {"quick": {"sweep": {"N": [512]}, "warmup": 0, "repeats": 2}},
           "figure": {"x": "N", "y": "density"}}
    with pytest.warns(UserWarning, match="no time, diverged at step 1"):
        result = harness.run(experiment.parse(raw, "<test>"), "quick", tmp_path, device="d")
    assert result.failed == ["variant=heavy scene=column N=512 C=0 query=cell27"]
    rows = results.read([result.path])
    heavy = rows[rows["variant"] == "heavy"]
    assert len(heavy) == 2 and heavy["ms"].isna().all()
    assert heavy["note"].str.contains("diverged at step 1: max speed").all()
    fine = rows[rows["variant"] == "vertex"]
    assert len(fine) == 4 and (fine["ms"] > 0).all()


def test_a_sweep_point_whose_step_can_never_meet_the_bound(tmp_path, capsys, ctx):
    """dt 1000 times the scene's: refused for that point (a row without a time, the reason in
    its note), never timed; the sweep goes on."""
    assert main(["run", "incremental_sort", "--profile", "quick", "--variants", "bitonic",
                 "--set", "dt_scale=1,1000", "--set", "warm_time=0", "--out",
                 str(tmp_path)]) == 0
    assert "1 without a time" in capsys.readouterr().out
    rows = results.read([tmp_path / "data" / "incremental_sort.csv"])
    bad = rows[rows["point"].str.contains("dt_scale=1000.0")]
    assert len(bad) == 1 and bad["ms"].isna().all()
    assert "sph.dt" in bad["note"].iloc[0] and "never meet it" in bad["note"].iloc[0]
    good = rows[rows["point"].str.contains("dt_scale=1.0 ")]
    assert len(good) == 3 and (good["ms"] > 0).all()


def test_a_warm_state_too_fast_for_the_points_step_is_a_point_without_a_time():
    """A warm-up state's speeds, not the user's scene, break the CFL bound of a scaled dt:
    the point is refused (its rows say why), not the sweep."""
    scene = Scene.load("column")
    fast = np.zeros_like(scene.positions)
    fast[0, 0] = 1e4
    with pytest.raises(PointError, match="the state column reached cannot start a run: "
                                         r"particles\[0\]\.velocity"):
        accuracy.scene_at(scene, scene.positions, fast)


def test_a_pressure_that_overflows_float32_is_not_read_back(ctx):
    """A hundred particles on one spot at the stiffest speed of sound: the Tait law's ratio^7
    overflows float32 before any step, and no state (the --steps 0 path) hands it out."""
    raw = scene_dict(**{"fluid": None, "sph.speed_of_sound": 8e13, "sph.dt": "cfl"})
    raw["particles"] = [{"position": [[0.5, 0.5, 0.5]] * 100, "spacing": 0.05}]
    with pytest.warns(UserWarning, match="coincide"):
        scene = Scene.from_dict(raw)
    with Simulation(scene) as sim:
        sim.prepare()
        with pytest.raises(DivergedError, match=r"the particles' pressure: 100 values are not "
                                                r"finite, the first at particle 0 \(inf\)"):
            sim.state()


@pytest.mark.parametrize("key, changes", [
    ("fluid[0].spacing", {"domain.max": [5e6] * 3, "sph.rest_density": 1e15,
                          "sph.smoothing_length": 1e6, "sph.gravity": [0.0, 0.0, 0.0],
                          "sph.dt": "cfl", "grid.cells": 4,
                          "fluid": [{"min": [0.0] * 3, "max": [2e6] * 3, "spacing": 5e5}]}),
    ("sph.smoothing_length", {"domain.max": [1e9] * 3, "sph.smoothing_length": 1e8,
                              "sph.gravity": [0.0, 0.0, 0.0], "sph.dt": "cfl",
                              "grid.cells": 4,
                              "fluid": [{"min": [0.0] * 3, "max": [5e8] * 3, "spacing": 5e7}]}),
])
def test_shader_constants_beyond_float32_are_refused_naming_the_key(key, changes):
    with pytest.raises(SceneError, match=re.escape(key) + r" = .*: the shader constant .* is "
                                         r"out of range: must lie within 1e-30 \.\. 1e\+30"):
        Scene.from_dict(scene_dict(**changes))
