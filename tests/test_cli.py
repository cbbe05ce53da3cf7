"""The CLI: results written, and bad input gets one line on stderr and exit 2."""

import subprocess
import sys

import numpy as np
import pytest

from fluidbench.cli import main
from fluidbench.scene import Scene


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "fluidbench.cli", *args], capture_output=True,
                          text=True, timeout=120)


def test_simulate_writes_state(tmp_path, capsys):
    out = tmp_path / "state.npz"
    assert main(["simulate", "column", "--steps", "3", "--out", str(out)]) == 0
    state = np.load(out)
    n = state["position"].shape[0]
    assert state["position"].shape == (n, 3) and state["velocity"].shape == (n, 3)
    assert state["density"].shape == (n,) and state["pressure"].shape == (n,)
    assert all(state[k].dtype == np.float32 for k in ("position", "velocity", "density",
                                                      "pressure"))
    printed = capsys.readouterr().out
    for stage in ("sort", "index", "density", "force"):
        assert stage in printed


def test_simulate_zero_steps_gives_initial_density(tmp_path):
    from fluidbench.scene import Scene
    from fluidbench.stages.density import density_reference

    out = tmp_path / "s.npz"
    assert main(["simulate", "column", "--steps", "0", "--out", str(out)]) == 0
    scene = Scene.load("column")
    state = np.load(out)
    np.testing.assert_allclose(state["position"], scene.positions, atol=1e-6)
    rho, _ = density_reference(scene, scene.positions - scene.domain.lo)
    np.testing.assert_allclose(state["density"], rho, rtol=1e-4)


@pytest.mark.parametrize(
    "args, words",
    [
        (["simulate", "no-such-scene", "--out", "x.npz"], ["no-such-scene", "cannot read"]),
        (["simulate", "column", "--steps", "-3", "--out", "x.npz"], ["--steps", ">= 0"]),
        (["simulate", "column", "--steps", "ten", "--out", "x.npz"], ["--steps"]),
        (["simulate", "column", "--out", "/proc/nope/x.npz"], ["--out"]),
        (["frobnicate"], ["invalid choice"]),
    ],
)
def test_bad_input_is_one_line_and_exit_2(tmp_path, args, words):
    result = subprocess.run([sys.executable, "-m", "fluidbench.cli", *args], capture_output=True,
                            text=True, timeout=120, cwd=tmp_path)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.stderr
    for word in words:
        assert word in lines[0]


def test_bad_scene_key_via_cli(tmp_path):
    scene = tmp_path / "bad.toml"
    scene.write_text('[sph]\nsmoothing_length = -0.1\ndt = 1e-4\n[[fluid]]\n'
                     'min = [0,0,0]\nmax = [0.5,0.5,0.5]\nspacing = 0.1\n')
    result = run_cli("simulate", str(scene), "--out", str(tmp_path / "s.npz"))
    assert result.returncode == 2
    assert "sph.smoothing_length" in result.stderr and "> 0" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "s.npz").exists()


def test_device_report(capsys):
    assert main(["device"]) == 0
    out = capsys.readouterr().out
    assert "renderer" in out and "GLES 3.2 minimums" in out
    assert "GL_MAX_TRANSFORM_FEEDBACK_SEPARATE_ATTRIBS" in out


def test_simulate_builds_no_surface_unless_asked(tmp_path, capsys):
    """The state is the physics alone: the surface (field, marching cubes) is built and timed
    only with --surface, and the state written is the same either way."""
    plain, timed = tmp_path / "plain.npz", tmp_path / "timed.npz"
    assert main(["simulate", "drop", "--steps", "2", "--out", str(plain)]) == 0
    printed = capsys.readouterr().out
    assert "force" in printed and "field" not in printed and "mesh" not in printed
    assert main(["simulate", "drop", "--steps", "2", "--surface", "--out", str(timed)]) == 0
    printed = capsys.readouterr().out
    assert "field" in printed and "mesh" in printed
    a, b = np.load(plain), np.load(timed)
    for key in ("position", "velocity", "density", "pressure"):
        np.testing.assert_array_equal(a[key], b[key])


def test_surface_option_needs_a_surface(tmp_path, capsys):
    assert main(["simulate", "column", "--surface", "--out", str(tmp_path / "s.npz")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--surface" in err and "[surface]" in err


@pytest.mark.parametrize("command, refused", [
    ("field", ("mesh_stage", "Renderer")), ("mesh", ("Renderer",)), ("simulate", ("Surface",
                                                                                  "Renderer"))])
def test_each_command_builds_only_what_it_writes(tmp_path, monkeypatch, command, refused):
    """A stage a command does not write is never built: building it here fails the test."""
    from fluidbench import pipeline, registry

    def refuse(*args, **kwargs):
        raise AssertionError(f"{command} built a stage it does not need")

    for name in refused:
        monkeypatch.setattr(registry if name == "mesh_stage" else pipeline, name, refuse)
    suffix = {"field": ".npy", "mesh": ".ply", "simulate": ".npz"}[command]
    assert main([command, "drop", "--samples", "8", "--out", str(tmp_path / f"x{suffix}")]
                if command != "simulate" else
                [command, "drop", "--steps", "1", "--out", str(tmp_path / "x.npz")]) == 0


def test_a_misspelt_scene_suggests_the_shipped_one(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", "damm-break", "--out", "s.npz"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "did you mean dam-break?" in err, err


def test_a_local_name_of_a_shipped_scene_is_never_taken_silently(tmp_path, capsys,
                                                                  monkeypatch):
    """A file here named like a shipped scene is refused (which one was meant?); a folder
    cannot be a scene, so the shipped one is taken and a warning says so."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "drop").write_text("not a scene")
    assert main(["simulate", "drop", "--steps", "0", "--out", "s.npz"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "./drop" in err and "shipped" in err, err
    (tmp_path / "drop").unlink()
    (tmp_path / "drop").mkdir()
    assert main(["simulate", "drop", "--steps", "0", "--out", "s.npz"]) == 0
    assert "took the shipped scene" in capsys.readouterr().err


def test_version_and_no_command(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.startswith("fluidbench 0.")
    assert main([]) == 2
    assert capsys.readouterr().err.startswith("usage: fluidbench")


def test_list_names_the_peers_experiment(capsys):
    assert main(["list", "--profile", "quick"]) == 0
    out = capsys.readouterr().out
    assert "\n  peers " in out and "    grid " in out and "    mesh " in out


def test_every_option_says_its_default():
    """An option's help names its default (a value, or words: "the scene's", "none"); flags,
    which are off unless given, and required options have none to say."""
    import argparse

    from fluidbench.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    silent = []
    for name, command in sub.choices.items():
        formatter = command._get_formatter()
        for action in command._actions:
            if (not action.option_strings or action.required or action.nargs == 0
                    or isinstance(action, argparse._HelpAction)):
                continue
            text = formatter._expand_help(action) if action.help else ""
            if "default" not in text:
                silent.append(f"{name} {action.option_strings[0]}")
    assert not silent, f"options whose help does not say their default: {silent}"
    render = sub.choices["render"]
    steps = next(a for a in render._actions if a.dest == "steps")
    assert "(default 100)" in render._get_formatter()._expand_help(steps)
    mesh = sub.choices["mesh"]
    method = next(a for a in mesh._actions if a.dest == "method")
    assert "compact" in method.help


def test_particles_scales_a_scene(tmp_path, capsys):
    out = tmp_path / "s.npz"
    assert main(["simulate", "dam-break", "--particles", "2000", "--steps", "1", "--out",
                 str(out)]) == 0
    n = np.load(out)["position"].shape[0]
    assert n == Scene.load("dam-break").scaled(2000).n and 1000 < n < 4000
    field = tmp_path / "f.npz"
    assert main(["field", "drop", "--particles", "3000", "--samples", "8", "--out",
                 str(field)]) == 0
    assert "scaled" not in capsys.readouterr().err
    scene = tmp_path / "points.toml"
    scene.write_text('[sph]\nsmoothing_length = 0.1\ndt = 1e-4\n[[particles]]\n'
                     'position = [[0.5, 0.5, 0.5]]\nspacing = 0.05\n')
    assert main(["simulate", str(scene), "--particles", "100", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--particles" in err and "[[particles]]" in err


def test_run_takes_your_own_scene(tmp_path, capsys):
    from pathlib import Path

    from fluidbench.bench.results import read_one

    mine = tmp_path / "mine.toml"
    mine.write_text(Path(Scene.load("column").source).read_text()
                    .replace('name = "column"', 'name = "mine"'))
    assert main(["run", "update_vs_particles", "--quick", "--set", f"scene={mine}",
                 "--set", "N=600", "--out", str(tmp_path / "r")]) == 0
    rows = read_one(tmp_path / "r" / "data" / "update_vs_particles.csv")
    assert set(rows["scene"]) == {str(mine)}
    assert main(["run", "update_vs_particles", "--quick", "--set", "scene=nope.toml",
                 "--out", str(tmp_path / "r")]) == 2
    assert "or a scene .toml file" in capsys.readouterr().err
