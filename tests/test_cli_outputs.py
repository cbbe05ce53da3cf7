"""What the commands write carries what made it, and a run continues from its state."""

import tomllib

import numpy as np
import pytest
from conftest import scene_dict

from fluidbench.cli import main
from fluidbench.pipeline import Simulation
from fluidbench.ply import read_points
from fluidbench.scene import Scene

PARTICLES = ("position", "velocity", "density", "pressure")


def test_a_state_says_what_made_it(tmp_path, capsys):
    out = tmp_path / "s.npz"
    assert main(["simulate", "drop", "--steps", "3", "--out", str(out)]) == 0
    state = np.load(out)
    assert int(state["step"]) == 3
    scene = Scene.load("drop")
    assert float(state["dt"]) == scene.sph.dt
    assert float(state["time"]) == pytest.approx(3 * scene.sph.dt)
    assert tomllib.loads(str(state["scene"])) == {"name": "drop", **scene.raw}
    assert str(state["renderer"]) and str(state["commit"]) and str(state["version"])
    assert all(state[k].dtype == np.float32 for k in PARTICLES)


def test_from_continues_a_run_bit_for_bit(tmp_path, capsys):
    whole, part, rest = (tmp_path / f"{name}.npz" for name in ("whole", "part", "rest"))
    assert main(["simulate", "drop", "--steps", "40", "--out", str(whole)]) == 0
    assert main(["simulate", "drop", "--steps", "17", "--out", str(part)]) == 0
    assert main(["simulate", "--from", str(part), "--steps", "23", "--out", str(rest)]) == 0
    a, b = np.load(whole), np.load(rest)
    assert sorted(a.files) == sorted(b.files)
    for key in a.files:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


@pytest.mark.parametrize("overrides", [
    {"sph.dt": "cfl", "fluid": [{"min": [0.0, 0.0, 0.0], "max": [0.4, 0.6, 0.4],
                                 "spacing": 0.05, "velocity": [1.0, 0.0, 0.0]}]},
    {"backend": "compute", "grid.sort": "counting"},
    {"grid.sort": "incremental"},
    {"sph.wall_model": "mirror", "sph.kernel": "wendland", "grid.keys": "morton"},
], ids=["adaptive-dt", "compute-counting", "incremental", "mirror-morton"])
def test_restore_continues_every_pipeline_bit_for_bit(ctx, overrides):
    scene = Scene.from_dict(scene_dict(**overrides))
    with Simulation(scene, "force") as whole:
        whole.step(45)  # past two checks (16 steps), which narrow the walls compiled in
        want = whole.snapshot()
    with Simulation(scene, "force") as part:
        part.step(21)
        snapshot = part.snapshot()
    with Simulation(scene, "force") as rest:
        rest.restore(snapshot)
        rest.step(24)
        got = rest.snapshot()
    for key in want:
        np.testing.assert_array_equal(want[key], got[key], err_msg=key)


def test_from_refuses_what_it_cannot_continue(tmp_path, capsys):
    other = tmp_path / "other.npz"
    np.savez(other, position=np.zeros((3, 3)))
    assert main(["simulate", "--from", str(other), "--out", str(tmp_path / "s.npz")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--from" in err and "scene" in err, err
    assert main(["simulate", "drop", "--from", str(other), "--out", "x.npz"]) == 2
    assert "exactly one" in capsys.readouterr().err


def test_every_writes_a_sequence_of_states(tmp_path, capsys):
    folder = tmp_path / "states"
    assert main(["simulate", "column", "--steps", "5", "--every", "2", "--out",
                 str(folder)]) == 0
    names = sorted(p.name for p in folder.iterdir())
    assert names == [f"state_{k:06d}.npz" for k in (0, 2, 4, 5)]
    straight = tmp_path / "s.npz"
    assert main(["simulate", "column", "--steps", "5", "--out", str(straight)]) == 0
    for key in PARTICLES:
        np.testing.assert_array_equal(np.load(folder / names[-1])[key], np.load(straight)[key])
    first = np.load(folder / names[0])
    np.testing.assert_allclose(first["position"], Scene.load("column").positions, atol=1e-6)
    assert int(first["step"]) == 0 and float(first["density"].min()) > 0


def test_particles_as_ply_points(tmp_path, capsys):
    npz, ply = tmp_path / "s.npz", tmp_path / "s.ply"
    assert main(["simulate", "column", "--steps", "2", "--out", str(npz)]) == 0
    assert main(["simulate", "column", "--steps", "2", "--out", str(ply)]) == 0
    points, state = read_points(ply), np.load(npz)
    assert list(points) == ["x", "y", "z", "velocity_x", "velocity_y", "velocity_z", "density",
                            "pressure"]
    np.testing.assert_array_equal(np.stack([points[a] for a in "xyz"], axis=1),
                                  state["position"])
    np.testing.assert_array_equal(points["pressure"], state["pressure"])
    folder = tmp_path / "seq"
    assert main(["simulate", "column", "--steps", "2", "--every", "1", "--ply", "--out",
                 str(folder)]) == 0
    assert sorted(p.suffix for p in folder.iterdir()) == [".ply"] * 3
