"""Every input a user controls: one line naming the key and its range, exit 2, nothing lost.

Scene files, experiment files, command-line values, output paths and results CSVs, each bad in
the ways a user (or a script, or a full disk) makes them bad."""

import errno
import math
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import scene_dict, write_toml

from fluidbench import kernels, outputs
from fluidbench.cli import main
from fluidbench.errors import OutputError, SceneError
from fluidbench.scene import CoincidentParticlesWarning, FluidBox, Scene


def one_line(capsys, code, *words):
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2, err
    assert len(err) == 1, err
    assert "Traceback" not in err[0]
    for word in words:
        assert word in err[0], err[0]
    return err[0]


# --------------------------------------------------------------------------- scenes


@pytest.mark.parametrize("overrides, words", [
    ({"sph.smoothing_length": 1e-300}, ["sph.smoothing_length", ">="]),
    ({"sph.speed_of_sound": 1e300}, ["sph.speed_of_sound", "<="]),
    ({"sph.rest_density": 1e300}, ["sph.rest_density", "out of range"]),
    ({"sph.gravity": [0.0, -1e300, 0.0]}, ["sph.gravity", "<="]),
    ({"sph.dt": 0.05}, ["sph.dt", "lambda h / c", "never meet it"]),
    ({"sph.dt": 1e-300}, ["sph.dt", ">="]),
    ({"domain.max": [1e39, 1.0, 1.0]}, ["domain.max", "out of range"]),
    ({"camera.eye": [0.5, 0.5, 0.5], "camera.target": [0.5, 0.5, 0.5]}, ["camera.target"]),
    ({"name": "two\nlines"}, ["name", "printable characters on one line", "'two\\nlines'"]),
    ({"name": " "}, ["name", "1..100 printable"]),
    ({"camera.up": [0.0, 0.0, 1.0], "camera.eye": [0.5, 0.5, 3.0],
      "camera.target": [0.5, 0.5, 0.5]}, ["camera.up", "parallel"]),
])
def test_scene_values_beyond_float32_or_the_bound(overrides, words):
    with pytest.raises(SceneError) as err:
        Scene.from_dict(scene_dict(**overrides))
    for word in words:
        assert word in str(err.value)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("position, words", [
    ([[10**400, 0.5, 0.5]], "particles[0].position must be a list of [x, y, z] points of finite"),
    ([["0.5", 0.5, 0.5]], "particles[0].position[0] must be [x, y, z], three numbers, got ['0.5'"),
    ([[0.5, 0.5, 0.5], [True, 0.5, 0.5]], "particles[0].position[1] must be [x, y, z], three"),
    ([[0.5, 0.5]], "particles[0].position[0] must be [x, y, z]"),
    ("0.5 0.5 0.5", "particles[0].position must be a list of [x, y, z] points, got str"),
])
def test_particle_lists_hold_numbers_only(position, words):
    raw = scene_dict(**{"fluid": None})
    raw["particles"] = [{"position": position, "spacing": 0.05}]
    with pytest.raises(SceneError) as err:
        Scene.from_dict(raw)
    assert words in str(err.value)


def test_particle_count_is_checked_before_the_lattice_is_made(monkeypatch):
    def never(self):
        raise AssertionError("the lattice was made before the count was checked")

    monkeypatch.setattr(FluidBox, "lattice", never)
    with pytest.raises(SceneError, match=r"fluid\[0\]\.spacing = 0\.0001 gives 1\.25e\+11 "
                                         r"particles .* at most 33554432"):
        Scene.from_dict(scene_dict(**{"domain.max": [0.5, 0.5, 0.5], "fluid": [
            {"min": [0, 0, 0], "max": [0.5, 0.5, 0.5], "spacing": 1e-4}]}))


def test_a_soft_fluid_takes_a_step_gravity_can_resolve():
    scene = Scene.from_dict(scene_dict(**{"sph.speed_of_sound": 1e-30, "sph.dt": "cfl"}))
    assert scene.sph.dt == pytest.approx(kernels.FORCE_NUMBER * math.sqrt(0.1 / 9.81))
    assert kernels.force_dt(0.1, (0.0, 0.0, 0.0)) == math.inf


def test_overlapping_boxes_are_refused_and_coincident_points_warned():
    boxes = [{"min": [0.1, 0.0, 0.1], "max": [0.5, 0.4, 0.5], "spacing": 0.05},
             {"min": [0.3, 0.2, 0.3], "max": [0.7, 0.6, 0.7], "spacing": 0.05}]
    with pytest.raises(SceneError, match=r"fluid\[1\]\.min and max = .* overlap fluid\[0\]"):
        Scene.from_dict(scene_dict(fluid=boxes))
    touching = [boxes[0], {**boxes[1], "min": [0.5, 0.0, 0.1]}]
    Scene.from_dict(scene_dict(fluid=touching))  # sharing a face is not overlapping
    raw = scene_dict()
    raw["particles"] = [{"position": [[0.225, 0.025, 0.225]]}]  # a site of fluid[0]'s lattice
    with pytest.warns(CoincidentParticlesWarning, match=r"particles\[0\]\.position\[0\] .* "
                                                        r"fluid\[0\]"):
        Scene.from_dict(raw)


def test_warnings_before_a_refusal_leave_one_line(tmp_path, capsys):
    """A scene that warns (coincident particles, a query that misses neighbours) and is then
    refused: only the refusal is said."""
    raw = scene_dict(**{"domain.max": [5e6] * 3, "sph.rest_density": 1e15,
                        "sph.smoothing_length": 1e6, "sph.gravity": [0.0, 0.0, 0.0],
                        "sph.dt": "cfl", "grid.cells": 4,
                        "fluid": [{"min": [0.0] * 3, "max": [2e6] * 3, "spacing": 5e5}]})
    raw["particles"] = [{"position": [[2.5e5, 2.5e5, 2.5e5]]}]  # on fluid[0]'s first site
    path = tmp_path / "warns.toml"
    write_toml(path, raw)
    with pytest.warns(CoincidentParticlesWarning):  # what the one line leaves out
        with pytest.raises(SceneError, match="shader constant MASS"):
            Scene.from_dict(raw)
    one_line(capsys, main(["simulate", str(path), "--out", str(tmp_path / "s.npz")]),
             "fluid[0].spacing", "MASS")
    raw = scene_dict(**{"grid.query": "corner8", "sph.smoothing_length": 0.2})
    raw["particles"] = [{"position": [[0.225, 0.025, 0.225]]}]
    write_toml(path, raw)
    assert main(["simulate", str(path), "--steps", "1", "--out", str(tmp_path / "s.npz")]) == 0
    err = capsys.readouterr().err
    assert "warning" in err and "coincide" in err  # a command that runs shows them


def test_a_scene_file_that_never_ends_is_refused(tmp_path, capsys):
    one_line(capsys, main(["simulate", "/dev/zero", "--out", str(tmp_path / "s.npz")]),
             "/dev/zero: not a scene file: larger than 128 MiB")


def test_a_domain_far_from_the_origin_needs_h_its_coordinates_resolve():
    far = 1e12
    raw = scene_dict(**{"domain.min": [far] * 3, "domain.max": [far + 1.0] * 3,
                        "fluid": [{"min": [far + 0.2] * 3, "max": [far + 0.6] * 3,
                                   "spacing": 0.05}]})
    assert Scene.from_dict(raw).n > 0  # h = 0.1: 800 steps of 1.2e-4
    raw["sph"]["smoothing_length"] = 0.01
    with pytest.raises(SceneError, match=r"sph\.smoothing_length = 0\.01 is out of range: "
                                         r"float64 coordinates near the domain's corner 1e\+12"):
        Scene.from_dict(raw)


@pytest.mark.parametrize("text, words", [
    (b"[sph]\nsmoothing_length = 0.1\n\xff\xfe\n", ["not UTF-8"]),
    (b"x = " + b"[" * 2000 + b"]" * 2000 + b"\n", ["nested too deeply"]),
    (b"[sph\n", ["not valid TOML"]),
])
def test_unreadable_scene_files(tmp_path, capsys, text, words):
    path = tmp_path / "bad.toml"
    path.write_bytes(text)
    one_line(capsys, main(["simulate", str(path), "--out", str(tmp_path / "s.npz")]), *words)
    assert not (tmp_path / "s.npz").exists()


@pytest.mark.parametrize("command", ["simulate", "field", "render"])
def test_too_few_particles_name_the_option_and_the_fewest(tmp_path, capsys, command):
    """--particles below what a scene scales to (its h would pass the domain): the option
    is named with the count the scene does scale to, not the scaled key of a file that
    says something else."""
    import re

    from fluidbench.scene import ScaleError, Scene

    line = one_line(capsys, main([command, "dam-break", "--particles", "3", "--steps", "1",
                                  "--out", str(tmp_path / "x")]),
                    "--particles 3: must be at least", "dam-break.toml")
    least, fewest = map(int, re.search(r"at least (\d+) .* holds (\d+) particles",
                                       line).groups())
    scene = Scene.load("dam-break")
    with pytest.raises(ScaleError) as raised:
        scene.scaled(3)
    assert (raised.value.least, raised.value.fewest) == (least, fewest)
    assert scene.scaled(least).n == fewest  # what it names, it runs
    with pytest.raises(ScaleError):
        scene.scaled(least - 1)  # and nothing below it does
    assert not (tmp_path / "x").exists()


def test_an_empty_scene_argument_and_a_link_to_nowhere_say_what_they_are(tmp_path, capsys):
    one_line(capsys, main(["simulate", "", "--steps", "1", "--out", str(tmp_path / "s.npz")]),
             "scene '': empty")
    loop = tmp_path / "loop.toml"
    loop.symlink_to(loop)
    one_line(capsys, main(["simulate", str(loop), "--steps", "1", "--out",
                           str(tmp_path / "s.npz")]), "a link that leads to no file")


def test_a_grid_past_the_device_names_the_scene(tmp_path, capsys):
    scene = write_toml(tmp_path / "cells.toml", scene_dict(**{"grid.cells": [1024] * 3}))
    one_line(capsys, main(["simulate", str(scene), "--steps", "1", "--out",
                           str(tmp_path / "s.npz")]), f"{scene}: grid.cells gives")


# --------------------------------------------------------------------------- experiment files

GOOD = {"name": "tiny", "title": "t", "claim": "c", "workload": "sort",
        "variants": ["bitonic"], "stages": ["sort"], "parameters": {"C": 4},
        "profiles": {"quick": {"sweep": {"N": [16]}, "warmup": 0, "repeats": 1}},
        "figure": {"x": "N", "y": "sort"}}


def edited(**changes):
    raw = {k: (dict(v) if isinstance(v, dict) else v) for k, v in GOOD.items()}
    raw["profiles"] = {"quick": dict(GOOD["profiles"]["quick"])}
    for dotted, value in changes.items():
        *tables, key = dotted.split(".")
        node = raw
        for t in tables:
            node = node[t]
        if value is None:
            node.pop(key)
        else:
            node[key] = value
    return raw


@pytest.mark.parametrize("changes, words", [
    ({"profiles": [{"quick": 1}]}, ["profiles must be a table"]),
    ({"profiles.quick.warmup": "abc"}, ["profiles.quick.warmup must be an integer"]),
    ({"order": 1}, ["order is not a known key"]),
    ({"parameters": [1]}, ["parameters must be a table"]),
    ({"stages": 5}, ["stages must be a non-empty list"]),
    ({"stages": "sort"}, ["stages must be a non-empty list"]),
    ({"workload": ["sort"]}, ["workload = ['sort'] is not one of"]),
    ({"figure.x": None}, ["figure.x is required"]),
    ({"profiles.quick.sweep": 5}, ["profiles.quick.sweep must be a table"]),
    ({"checks": {"x": {"rule": "grows"}}}, ["checks must be an array of tables"]),
    ({"parameters": {}}, ["leaves C without a value"]),
    ({"profiles.quick.warmups": 1}, ["profiles.quick.warmups is not a known key", "warmup"]),
    ({"profiles.quick.repeats": 2.7}, ["profiles.quick.repeats must be an integer"]),
    ({"name": "../../evil"}, ["name = '../../evil' must be a plain name"]),
    ({"checks": [{"rule": "cheap", "stage": "sort"}]}, ["checks[0].than is required"]),
    ({"checks": [{"rule": "grows", "y": "warp"}]}, ["'warp' is not among the stages"]),
    ({"name": "sorting"}, ["name = 'sorting' is a shipped experiment's", "a name of its own"]),
    ({"profiles.quick.sweep": {"N": list(range(16, 16 + 30_000))}},
     ["the sweep has 30000 points", "at most 20000"]),
])
def test_bad_experiment_files(tmp_path, capsys, changes, words):
    path = write_toml(tmp_path / "exp.toml", edited(**changes))
    out = tmp_path / "out"
    one_line(capsys, main(["run", str(path), "--profile", "quick", "--out", str(out)]), *words)
    assert not (out / "data").exists() and not (tmp_path.parent / "evil.csv").exists()


def test_good_experiment_file_runs(tmp_path, capsys, ctx):
    path = write_toml(tmp_path / "exp.toml", GOOD)
    assert main(["run", str(path), "--profile", "quick", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "data" / "tiny.csv").is_file()


def test_non_utf8_experiment_file(tmp_path, capsys):
    path = tmp_path / "exp.toml"
    path.write_bytes(b'name = "\xff"\n')
    one_line(capsys, main(["run", str(path), "--out", str(tmp_path)]), "not UTF-8")


@pytest.mark.parametrize("scene_text, words", [
    ("garbage = [\n", ["not valid TOML"]),
    ("[domain]\nmin = [0, 0, 0]\nmax = [1, 1, 1]\n[sph]\nsmoothing_length = 0.1\n"
     "[[fluid]]\nmin = [0, 0, 0]\nmax = [0.5, 0.5, 0.5]\nspacing = 0.05\n", ["sph.dt"]),
    ("[domain]\nmin = [0, 0, 0]\nmax = [1, 1, 1]\n[sph]\nsmoothing_length = 0.1\n"
     "dt = 1e-4\n[[particles]]\nposition = [[0.5, 0.5, 0.5]]\nspacing = 0.05\n",
     ["[[particles]]", "only [[fluid]] boxes"]),
])
def test_a_sweep_scene_that_cannot_run_is_refused_before_any_row(tmp_path, capsys,
                                                                   scene_text, words):
    """--set scene=FILE: the file is read and validated before the first point, so a bad
    one is one line and exit 2, not rows without a time."""
    scene = tmp_path / "mine.toml"
    scene.write_text(scene_text)
    one_line(capsys, main(["run", "update_vs_cells", "--quick", "--variants", "vertex", "--set",
                           f"scene={scene}", "--set", "C=8", "--out", str(tmp_path / "o")]),
             "parameter scene", *words)
    assert not (tmp_path / "o" / "data").exists()


@pytest.mark.parametrize("name", ["peers_grid", "peers_step", "tune"])
def test_an_experiment_named_as_another_commands_rows_is_refused(tmp_path, capsys, name):
    from fluidbench.shipped import EXPERIMENT_DIR

    text = (EXPERIMENT_DIR / "sorting.toml").read_text()
    mine = tmp_path / "mine.toml"
    mine.write_text(re.sub(r'^name = "sorting"', f'name = "{name}"', text, flags=re.M))
    assert f'name = "{name}"' in mine.read_text()
    one_line(capsys, main(["run", str(mine), "--quick", "--out", str(tmp_path / "o")]),
             f"name = {name!r}", f"{name}.csv")
    assert not (tmp_path / "o" / "data").exists()


def test_the_reserved_experiment_names_are_the_peers_csvs():
    from fluidbench.bench import experiment
    from fluidbench.bench.peers.work import WORKS

    assert {f"peers_{work}" for work in WORKS} <= set(experiment.RESERVED)


def test_sweeps_whose_union_passes_the_point_cap_are_refused(tmp_path, capsys):
    from fluidbench.limits import MAX_POINTS
    from fluidbench.shipped import EXPERIMENT_DIR

    text = (EXPERIMENT_DIR / "sorting.toml").read_text()
    per = MAX_POINTS // 4  # each also-sweep within the cap, five of them past it
    values = [", ".join(str(2 + k * per + i) for i in range(per)) for k in range(5)]
    also = ", ".join(f"{{ N = [{v}] }}" for v in values)
    text = re.sub(r'^name = "sorting"', 'name = "many"', text, flags=re.M)
    text = text.replace("[profiles.quick]\n", f"[profiles.quick]\nalso = [{also}]\n", 1)
    mine = tmp_path / "many.toml"
    mine.write_text(text)
    one_line(capsys, main(["run", str(mine), "--quick", "--variants", "bitonic", "--out",
                           str(tmp_path / "o")]), f"at most {MAX_POINTS}")
    assert not (tmp_path / "o" / "data").exists()


# --------------------------------------------------------------------------- output paths


def test_run_out_is_a_file(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    one_line(capsys, main(["run", "sorting", "--quick", "--out", str(tmp_path / "file")]),
             "is a file, expected a folder")


def test_results_csv_is_a_folder(tmp_path, capsys):
    (tmp_path / "data" / "sorting.csv").mkdir(parents=True)
    one_line(capsys, main(["run", "sorting", "--quick", "--set", "N=16", "--variants",
                           "bitonic", "--out", str(tmp_path)]), "sorting.csv", "folder")


def test_out_under_proc(capsys):
    one_line(capsys, main(["run", "sorting", "--quick", "--out", "/proc/x"]), "--out /proc/x")


def _results_with(out, line):
    """A results CSV of this version's header and one row no reader takes."""
    from fluidbench.bench import results

    (out / "data").mkdir()
    (out / "data" / "sorting.csv").write_text(",".join(results.COLUMNS) + "\n" + line)


@pytest.mark.parametrize("setup, words", [
    (lambda out: (out / "data").write_text("x"), ["data", "is a file, expected a folder"]),
    (lambda out: (out / "data" / "sorting.csv").mkdir(parents=True), ["sorting.csv", "folder"]),
    (lambda out: (out / "data").mkdir() or (out / "data" / "sorting.csv").write_text(
        "a,b,c\n1,2,3\n"), ["sorting.csv", "columns differ from this version's schema"]),
    (lambda out: _results_with(out, "not,a,valid,row\n"),
     ["sorting.csv: line 2, column", "is not"]),
    (lambda out: _results_with(out, 'garbage,row,"unterminated\n'),
     ["sorting.csv: line 2"]),
])
def test_a_results_target_is_checked_before_any_point_is_measured(tmp_path, capsys,
                                                                  monkeypatch, setup, words):
    from fluidbench.bench import harness

    def measured(*args, **kwargs):
        raise AssertionError("a point was measured before the CSV was checked")

    monkeypatch.setattr(harness, "measure_point", measured)
    setup(tmp_path)
    one_line(capsys, main(["run", "sorting", "--quick", "--set", "N=16", "--variants",
                           "bitonic", "--out", str(tmp_path)]), *words)


@pytest.mark.parametrize("target, words", [
    ("/dev/null", ["/dev/null is not a regular file"]),
    ("/proc/x.npz", ["--out /proc/x.npz"]),
    ("{tmp}/folder/", ["expected a file name, not a folder"]),
    ("{tmp}/folder/.", ["expected a file name, not a folder"]),
])
def test_simulate_targets_that_cannot_take_the_file(tmp_path, capsys, monkeypatch, target,
                                                    words):
    from fluidbench import pipeline

    monkeypatch.setattr(pipeline, "Simulation", None)  # no simulation may start
    one_line(capsys, main(["simulate", "column", "--steps", "1", "--out",
                           target.format(tmp=tmp_path)]), *words)


def test_simulate_out_names_the_file_it_writes(tmp_path, capsys):
    (tmp_path / "isdir.npz").mkdir()
    one_line(capsys, main(["simulate", "column", "--steps", "1", "--out",
                           str(tmp_path / "isdir")]), "isdir.npz is a folder")
    assert main(["simulate", "column", "--steps", "1", "--out", str(tmp_path / "x")]) == 0
    assert f"wrote {tmp_path / 'x.npz'} " in capsys.readouterr().out
    assert (tmp_path / "x.npz").is_file() and not (tmp_path / "x").exists()


def test_field_never_overwrites_its_scene(tmp_path, capsys):
    scene = write_toml(tmp_path / "victim.toml", {**scene_dict(), "surface": {"samples": 8}})
    before = scene.read_bytes()
    one_line(capsys, main(["field", str(scene), "--out", str(scene)]), "is the input")
    assert scene.read_bytes() == before


def test_report_out_is_one_of_its_csvs(tmp_path, capsys):
    csv = tmp_path / "good.csv"
    csv.write_text(",".join(__import__("fluidbench.bench.results",
                                       fromlist=["COLUMNS"]).COLUMNS) + "\n")
    one_line(capsys, main(["report", str(csv), "--out", str(csv)]), "is a file")


def test_full_disk_keeps_the_old_file_whole(tmp_path, capsys, monkeypatch):
    out = tmp_path / "state.npz"
    out.write_bytes(b"the previous state")

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(outputs.os, "fsync", full)
    one_line(capsys, main(["simulate", "column", "--steps", "1", "--out", str(out)]),
             "cannot write", "No space left on device")
    assert out.read_bytes() == b"the previous state"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["state.npz"]
    with pytest.raises(OutputError):
        outputs.write_text(tmp_path / "other.txt", "x")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["state.npz"]


def test_empty_npy_for_mesh(tmp_path, capsys):
    (tmp_path / "e.npy").write_bytes(b"")
    one_line(capsys, main(["mesh", "--field", str(tmp_path / "e.npy"), "--iso", "0.5",
                           "--out", str(tmp_path / "m.ply")]), "cannot read a .npy")


def test_a_file_that_is_no_npz_is_named_so(tmp_path, capsys):
    """Not NumPy's advice to unpickle: what the option expects."""
    text = tmp_path / "scene.toml"
    text.write_text("name = 'x'\n")
    line = one_line(capsys, main(["simulate", "--from", str(text), "--out",
                                  str(tmp_path / "s.npz")]), "--from", "not an .npz file")
    assert "pickle" not in line
    line = one_line(capsys, main(["mesh", "--field", str(text), "--iso", "0.5", "--out",
                                  str(tmp_path / "m.ply")]), "--field", "not a .npy or .npz")
    assert "pickle" not in line
    folder = tmp_path / "folder.npz"  # a file that cannot be read is not called a wrong one
    folder.mkdir()
    one_line(capsys, main(["simulate", "--from", str(folder), "--out", str(tmp_path / "s.npz")]),
             "--from", "cannot read an .npz file")
    one_line(capsys, main(["mesh", "--field", str(folder), "--iso", "0.5", "--out",
                           str(tmp_path / "m.ply")]), "--field", "cannot read a .npy or .npz")


def test_a_state_with_a_negative_step_is_refused(tmp_path, capsys):
    state = tmp_path / "s.npz"
    assert main(["simulate", "column", "--particles", "200", "--steps", "0", "--out",
                 str(state)]) == 0
    capsys.readouterr()
    data = dict(np.load(state))
    data["step"] = np.int64(-5)
    forged = tmp_path / "forged.npz"
    np.savez(forged, **data)
    one_line(capsys, main(["simulate", "--from", str(forged), "--steps", "1", "--out",
                           str(tmp_path / "next.npz")]), "--from", "step", ">= 0")
    assert not (tmp_path / "next.npz").exists()


@pytest.mark.parametrize("argv, words", [
    (["simulate", "column", "--ply", "--out", "{tmp}/y.npz"], ["--out", "names an .npz"]),
    (["simulate", "column", "--out", "{tmp}/y.npy"], ["--out", "names a .npy"]),
    (["mesh", "drop", "--samples", "8", "--out", "{tmp}/m.npz"], ["--out", "ending in .ply"]),
    (["run", "sorting", "--quick", "--variants", "", "--out", "{tmp}"], ["--variants: empty"]),
    (["serve", "--chromium", "/nonexistent", "--out", "{tmp}"], ["--chromium goes with"]),
])
def test_an_output_named_as_another_format_or_an_empty_option_is_refused(
        tmp_path, capsys, argv, words):
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    one_line(capsys, main(argv), *words)
    assert not [p for p in tmp_path.iterdir() if p.name not in ("data",)]


# --------------------------------------------------------------------------- numbers into float32


@pytest.mark.parametrize("args, words", [
    (["--eye", "nan", "0", "0"], ["--eye", "finite"]),
    (["--eye", "inf", "0", "0"], ["--eye", "finite"]),
    (["--target", "1e39", "0", "0"], ["--target", "out of range"]),
])
def test_render_camera_values(tmp_path, capsys, args, words):
    code = main(["render", "drop", "--steps", "0", "--out", str(tmp_path / "f"), *args])
    one_line(capsys, code, *words)
    assert not (tmp_path / "f").exists() or not list((tmp_path / "f").iterdir())


def sphere(s, scale=1.0):
    x = np.linspace(-1, 1, s)
    g = np.meshgrid(x, x, x, indexing="ij")
    return scale * (1.0 - np.sqrt(sum(a * a for a in g)))


@pytest.mark.parametrize("scale", [1e300, 1e38, 1e-300])
def test_mesh_of_fields_at_the_ends_of_float64(tmp_path, capsys, scale):
    from fluidbench.ply import read_ply

    field = tmp_path / "f.npy"
    np.save(field, sphere(24, scale))
    out = tmp_path / "m.ply"
    assert main(["mesh", "--field", str(field), "--iso", str(0.5 * scale), "--out",
                 str(out)]) == 0
    vertices, normals, faces = read_ply(out)
    assert len(faces) > 100 and np.all(np.isfinite(vertices)) and np.all(np.isfinite(normals))
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-4)
    # the sphere of radius 1/2 about the centre of the unit cube
    np.testing.assert_allclose(np.linalg.norm(vertices - 0.5, axis=1), 0.25, atol=0.02)


def test_mesh_bounds_beyond_float32(tmp_path, capsys):
    np.save(tmp_path / "f.npy", sphere(8))
    one_line(capsys, main(["mesh", "--field", str(tmp_path / "f.npy"), "--iso", "0.5",
                           "--bounds", "0", "0", "0", "1e39", "1", "1", "--out",
                           str(tmp_path / "m.ply")]), "--bounds", "out of range")


@pytest.mark.parametrize("iso, words", [("5", "outside the field's range"),
                                        ("0.5", "constant")])
def test_an_empty_surface_is_said(tmp_path, capsys, iso, words):
    field = sphere(8) if words != "constant" else np.full((8, 8, 8), 0.25)
    np.save(tmp_path / "f.npy", field)
    assert main(["mesh", "--field", str(tmp_path / "f.npy"), "--iso", iso, "--out",
                 str(tmp_path / "m.ply")]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "the iso surface is empty" in err[0] and words in err[0]


def test_an_odd_frame_is_refused_for_a_video_up_front(tmp_path, capsys):
    one_line(capsys, main(["render", "drop", "--steps", "0", "--size", "65x48", "--video",
                           str(tmp_path / "v.mp4"), "--out", str(tmp_path / "f")]),
             "65x48", "even")
    assert not (tmp_path / "v.mp4").exists()


# --------------------------------------------------------------------------- results CSVs


def results_csv(tmp_path, name="rows.csv", **cells):
    from fluidbench.bench.results import COLUMNS

    row = {"experiment": "sorting", "variant": "bitonic", "device": "d", "renderer": "r",
           "N": "16", "C": "4", "stage": "sort", "repeat": "0", "ms": "1.5", "point": "p",
           "profile": "quick", **cells}
    path = tmp_path / name
    path.write_text(",".join(COLUMNS) + "\n" + ",".join(row.get(c, "") for c in COLUMNS)
                    + "\n")
    return path


@pytest.mark.parametrize("cells, words", [
    ({"ms": "abc"}, ["line 2, column ms", "'abc'"]),
    ({"ms": "inf"}, ["column ms", "> 0"]),
    ({"ms": "-1"}, ["column ms"]),
    ({"N": "big"}, ["column N", "integer"]),
    ({"N": "1.5"}, ["column N", "integer"]),
    ({"stage": "warp"}, ["column stage", "'warp'", "one of"]),
    ({"repeat": "x"}, ["column repeat"]),
    ({"device": ""}, ["column device", "filled in"]),
])
def test_bad_rows_name_file_line_and_column(tmp_path, capsys, cells, words):
    path = results_csv(tmp_path, **cells)
    for command in ("report", "plot"):
        one_line(capsys, main([command, str(path), "--out", str(tmp_path / "r")]),
                 str(path), *words)


def test_resume_over_a_bad_row(tmp_path, capsys):
    (tmp_path / "data").mkdir()
    results_csv(tmp_path / "data", "sorting.csv", repeat="x")
    one_line(capsys, main(["run", "sorting", "--quick", "--resume", "--out", str(tmp_path)]),
             "column repeat")


def test_header_only_and_unknown_experiment_csvs_still_report(tmp_path, capsys):
    from fluidbench.bench.results import COLUMNS

    empty = tmp_path / "empty.csv"
    empty.write_text(",".join(COLUMNS) + "\n")
    other = results_csv(tmp_path, "other.csv", experiment="nobody")
    out = tmp_path / "r"
    assert main(["report", str(empty), str(other), "--out", str(out)]) == 0
    text = (out / "REPORT.md").read_text()
    assert "No rows of a known experiment" in text
    assert "unknown experiments left out: nobody" in capsys.readouterr().err


@pytest.mark.parametrize("column, cell", [("curve", "garbage;1 2 3"), ("regions", "nonsense"),
                                          ("fronts", "a b;c")])
def test_a_table_cell_edited_out_of_shape_is_a_line_not_a_crash(tmp_path, capsys, column,
                                                                 cell):
    """The validation's curve, regions and fronts cells hold tables that the report parses
    back: one out of shape is refused on reading, before report writes anything."""
    import csv as csv_module

    shipped = Path(__file__).resolve().parents[1] / "reports" / "data" / "validation.csv"
    with shipped.open(newline="") as f:
        rows = list(csv_module.reader(f))
    at = rows[0].index(column)
    line = next(k for k, row in enumerate(rows) if k and row[at])
    rows[line][at] = cell
    bad = tmp_path / "validation.csv"
    with bad.open("w", newline="") as f:
        csv_module.writer(f, lineterminator="\n").writerows(rows)
    out = tmp_path / "out"
    one_line(capsys, main(["report", str(bad), "--out", str(out)]),
             f"line {line + 1}, column {column}", repr(cell))
    assert not out.exists() or not any(out.rglob("*.*"))


def test_a_report_whose_report_file_is_a_folder_draws_nothing(tmp_path, capsys):
    shipped = Path(__file__).resolve().parents[1] / "reports" / "data" / "sorting.csv"
    out = tmp_path / "out"
    (out / "REPORT.md").mkdir(parents=True)
    one_line(capsys, main(["report", str(shipped), "--out", str(out)]), "REPORT.md")
    assert sorted(p.name for p in out.iterdir()) == ["REPORT.md"]  # no figures, no tables


# --------------------------------------------------------------------------- interrupts


def run_cli_until(args, signum, cwd, wait_for):
    """Start the CLI, send ``signum`` once ``wait_for`` exists, return (code, stderr)."""
    import time

    proc = subprocess.Popen([sys.executable, "-m", "fluidbench.cli", *args], cwd=cwd,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not wait_for() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=120)
    return proc.returncode, err


@pytest.mark.parametrize("signum, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_interrupted_run_keeps_its_points_and_says_so(tmp_path, signum, code):
    csv = tmp_path / "data" / "sorting.csv"
    got, err = run_cli_until(["run", "sorting", "--profile", "default", "--variants",
                              "bitonic", "--out", str(tmp_path)], signum, tmp_path,
                             lambda: csv.exists())
    assert got == code, err
    lines = err.strip().splitlines()
    assert lines[-1].startswith("fluidbench: interrupted; kept what was written whole: ")
    assert str(csv) in lines[-1]
    from fluidbench.bench import results

    assert len(results.read([csv])) >= 3


def test_interrupted_simulate_says_nothing_was_written(tmp_path):
    started = tmp_path / "started"
    scene = write_toml(tmp_path / "slow.toml", scene_dict())
    env_code = ("import sys, pathlib; from fluidbench import cli, pipeline\n"
                "step = pipeline.Simulation.step\n"
                "def slow(self, k=1):\n"
                f"    pathlib.Path({str(started)!r}).touch()\n"
                "    return step(self, k)\n"
                "pipeline.Simulation.step = slow\n"
                "sys.exit(cli.main(sys.argv[1:]))\n")
    proc = subprocess.Popen([sys.executable, "-c", env_code, "simulate", str(scene), "--steps",
                             "100000", "--out", str(tmp_path / "s.npz")],
                            stderr=subprocess.PIPE, text=True)
    import time

    while not started.exists() and proc.poll() is None:
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143
    assert err.strip().splitlines()[-1] == "fluidbench: interrupted; nothing was written"
    assert not (tmp_path / "s.npz").exists()
    assert not [p for p in os.listdir(tmp_path) if p.endswith(".part")]


class _StopWhileImporting:
    """A finder that stops the process (SIGINT's KeyboardInterrupt, or a real SIGTERM) as
    the CLI module is imported, which is where a command spends its first half second."""

    def __init__(self, signum):
        self.signum = signum

    def find_spec(self, name, path=None, target=None):
        if name == "fluidbench.cli":
            if self.signum == signal.SIGINT:
                raise KeyboardInterrupt
            os.kill(os.getpid(), self.signum)
        return None


@pytest.mark.parametrize("signum, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_a_command_stopped_while_it_starts_says_one_line(monkeypatch, capsys, signum, code):
    from fluidbench import entry

    monkeypatch.delitem(sys.modules, "fluidbench.cli")
    monkeypatch.setattr(sys, "meta_path", [_StopWhileImporting(signum), *sys.meta_path])
    monkeypatch.setattr(sys, "argv", ["fluidbench", "list"])
    previous = signal.getsignal(signal.SIGTERM)
    assert entry.run() == code
    assert capsys.readouterr().err == "fluidbench: interrupted; nothing was written\n"
    assert signal.getsignal(signal.SIGTERM) is previous


def test_a_command_gives_back_the_signal_handlers_it_found(capsys):
    """main handles SIGINT and SIGTERM while it runs, and leaves a caller's own SIGINT
    handler alone."""
    from fluidbench.cli import main

    term = signal.getsignal(signal.SIGTERM)
    assert main(["list"]) == 0
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    assert signal.getsignal(signal.SIGTERM) is term

    def own(signum, frame):
        pass

    previous = signal.signal(signal.SIGINT, own)
    try:
        assert main(["list"]) == 0
        assert signal.getsignal(signal.SIGINT) is own
    finally:
        signal.signal(signal.SIGINT, previous)


def test_negative_numbers_in_scientific_notation_are_values():
    from fluidbench.cli import build_parser

    args = build_parser().parse_args(["render", "drop", "--out", "x", "--eye", "-1e1",
                                      "-2.5E-1", "3", "--target", "-.5", "-5", "-1e+0"])
    assert args.eye == [-10.0, -0.25, 3.0] and args.target == [-0.5, -5.0, -1.0]


def test_a_device_label_with_a_bar_stays_one_markdown_cell():
    from fluidbench.bench.report import markdown_table

    table = markdown_table(["device", "ms"], [["phone | A", 1.5]])
    assert table.splitlines()[2] == "| phone \\| A | 1.5 |"


def test_a_mesh_beyond_float32_is_not_written(tmp_path):
    from fluidbench.ply import write_ply

    faces = np.array([[0, 1, 2]])
    normals = np.tile([0.0, 0.0, 1.0], (3, 1))
    for vertices in (np.array([[0.0, 0, 0], [1e39, 0, 0], [0, 1, 0]]),
                     np.array([[0.0, 0, 0], [np.nan, 0, 0], [0, 1, 0]])):
        with pytest.raises(ValueError, match="not all finite in float32; not written"):
            write_ply(tmp_path / "m.ply", vertices, normals, faces)
    assert not (tmp_path / "m.ply").exists()


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
@pytest.mark.parametrize("signum, raised", [(signal.SIGTERM, "Interrupted"),
                                            (signal.SIGINT, "KeyboardInterrupt")])
def test_a_signal_swallowed_by_a_finaliser_is_raised_again_between_points(signum, raised):
    """Python drops an exception raised inside ``__del__`` (a GL object freed by the
    collector when the signal lands); the sweep asks again after each point."""
    from fluidbench import errors

    expected = errors.Interrupted if raised == "Interrupted" else KeyboardInterrupt

    class Finalised:
        def __del__(self) -> None:
            errors.interrupt(signum)

    errors.forget_interrupts()
    errors.check_interrupted()  # nothing came yet
    try:
        obj = Finalised()
        del obj  # raised in __del__ and printed, not propagated
        with pytest.raises(expected):
            errors.check_interrupted()
        with pytest.raises(expected):
            errors.check_interrupted()  # until the next command forgets it
    finally:
        errors.forget_interrupts()
    errors.check_interrupted()
