"""Properties that keep the command line honest, over generated inputs (hypothesis).

Scene files, experiment files, argument lists and results CSVs, valid and broken: whatever
they are, a command exits 0, 2 (bad input) or 130 (interrupted), says why in one line when it
is 2, raises nothing (a traceback is a failed example), and writes no NaN or inf.

The examples are few enough for ``make test``; ``FLUIDBENCH_EXAMPLES=2000`` runs a long search.
"""

import contextlib
import io
import os
import re
import tempfile
from pathlib import Path

import numpy as np
import pytest
from conftest import scene_dict, write_toml
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from fluidbench.bench import experiment
from fluidbench.bench.results import COLUMNS
from fluidbench.cli import main
from fluidbench.errors import InputError

SCALE = int(os.environ.get("FLUIDBENCH_EXAMPLES", "0")) or None


def examples(n: int) -> settings:
    return settings(max_examples=SCALE or n, deadline=None, derandomize=SCALE is None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def run(argv):
    """``main(argv)`` with stderr captured: (exit code, stderr lines)."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(argv)
    lines = err.getvalue().strip().splitlines()
    assert code in (0, 2, 130), (code, lines)
    if code == 2:
        assert len(lines) == 1, lines
    assert not any("Traceback" in line for line in lines), lines
    return code, lines


NOT_FINITE = re.compile(r"(?<![\w.])(nan|inf|-inf)(?![\w.])", re.IGNORECASE)


def assert_finite_files(folder: Path) -> None:
    for path in folder.rglob("*"):
        if path.suffix in (".md", ".csv", ".ply_header"):
            found = NOT_FINITE.search(path.read_text(errors="replace"))
            assert found is None, f"{path}: {found.group(0)!r}"
        elif path.suffix in (".npz", ".npy"):
            data = np.load(path)
            arrays = [data[k] for k in data.files] if hasattr(data, "files") else [data]
            # the numbers (a state also holds text: its scene, commit and renderer)
            assert all(np.all(np.isfinite(a)) for a in arrays if a.dtype.kind in "fc"), path


# --------------------------------------------------------------------------- values

weird = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, -1, 1e-300, 1e300, 1e38, 3.5e38, 1e39, -0.0, 2**63, -(2**70)]),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.text(max_size=8), st.booleans(),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=4),
    st.dictionaries(st.sampled_from(["a", "min", "x"]), st.integers(), max_size=2),
)


def sane(low, high):
    return st.floats(low, high, allow_nan=False)


SCENE_KEYS = {
    "domain.min": st.lists(sane(-1, 0.2), min_size=3, max_size=3),
    "domain.max": st.lists(sane(0.6, 1.2), min_size=3, max_size=3),
    "sph.smoothing_length": sane(0.06, 0.3),
    "sph.rest_density": sane(1.0, 5000.0),
    "sph.speed_of_sound": sane(1.0, 100.0),
    "sph.viscosity": sane(0.0, 10.0),
    "sph.artificial_viscosity": sane(0.0, 2.0),
    "sph.gravity": st.lists(sane(-50, 50), min_size=3, max_size=3),
    "sph.dt": st.one_of(sane(1e-6, 3e-3), st.just("cfl")),
    "sph.wall_restitution": sane(0.0, 1.0),
    "sph.cfl": sane(0.05, 1.0),
    "grid.cells": st.integers(1, 24),
    "grid.query": st.sampled_from(["corner8", "cell27"]),
    "grid.sort": st.sampled_from(["bitonic", "counting", "incremental"]),
    "backend": st.sampled_from(["vertex", "compute"]),
    "fluid": st.just(None),
    "surface": st.fixed_dictionaries({"samples": st.integers(2, 12),
                                      "iso": sane(0.1, 0.9),
                                      "method": st.sampled_from(["classic", "geometry",
                                                                 "compact"])}),
}


@st.composite
def scenes(draw):
    raw = scene_dict()
    for key in draw(st.lists(st.sampled_from(sorted(SCENE_KEYS)), max_size=5, unique=True)):
        value = draw(st.one_of(SCENE_KEYS[key], weird) if draw(st.booleans())
                     else SCENE_KEYS[key])
        *tables, last = key.split(".")
        node = raw
        for t in tables:
            node = node.setdefault(t, {})
        if value is None:
            node.pop(last, None)
        else:
            node[last] = value
    if "fluid" not in raw or draw(st.booleans()):
        points = draw(st.lists(st.lists(sane(0.0, 1.0), min_size=3, max_size=3),
                               min_size=1, max_size=30))
        raw["particles"] = [{"position": points, "spacing": 0.05}]
    if draw(st.booleans()):
        raw[draw(st.sampled_from(["sph", "grid", "camera", "domain"]))] = {
            **raw.get("sph", {}), draw(st.text(min_size=1, max_size=6).filter(
                lambda k: k.isidentifier())): draw(weird)}
    return raw


@examples(100)
@given(scenes())
def test_any_scene_file(raw):
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        try:
            path = write_toml(folder / "scene.toml", raw)
        except (ValueError, OverflowError):
            return  # a value TOML cannot spell
        code, _ = run(["simulate", str(path), "--steps", "2", "--out",
                       str(folder / "out" / "state.npz")])
        event(f"exit {code}")
        if code == 0:
            assert (folder / "out" / "state.npz").is_file()
        assert_finite_files(folder / "out")


# --------------------------------------------------------------------------- experiment files

GOOD = {"name": "tiny", "title": "t", "claim": "c", "workload": "sort",
        "variants": ["bitonic"], "stages": ["sort"], "parameters": {"C": 4},
        "profiles": {"quick": {"sweep": {"N": [16]}, "warmup": 0, "repeats": 1}},
        "figure": {"x": "N", "y": "sort"},
        "checks": [{"rule": "grows", "x": "N", "y": "sort"}]}

EXPERIMENT_KEYS = ["name", "title", "claim", "workload", "variants", "stages", "parameters",
                   "parameters.C", "parameters.N", "profiles", "profiles.quick",
                   "profiles.quick.sweep", "profiles.quick.sweep.N", "profiles.quick.warmup",
                   "profiles.quick.repeats", "profiles.quick.also", "profiles.full", "figure",
                   "figure.x", "figure.y", "figure.series", "figure.logx", "checks",
                   "section", "unknown"]


@st.composite
def experiments(draw):
    import copy

    raw = copy.deepcopy(GOOD)
    for key in draw(st.lists(st.sampled_from(EXPERIMENT_KEYS), max_size=4, unique=True)):
        *tables, last = key.split(".")
        node = raw
        for t in tables:
            if not isinstance(node.get(t), dict):
                node[t] = {}
            node = node[t]
        if draw(st.booleans()):
            node.pop(last, None)
        else:
            node[last] = draw(weird)
    return raw


@examples(300)
@given(experiments())
def test_any_experiment_definition(raw):
    try:
        exp = experiment.parse(raw, "<generated>")
    except InputError as exc:
        assert "\n" not in str(exc)
        return
    for profile in exp.profiles:
        try:
            exp.points(profile)
        except InputError as exc:
            assert "\n" not in str(exc)


# --------------------------------------------------------------------------- argument lists

OPTION_VALUES = st.one_of(st.sampled_from(["0", "1", "-1", "2", "nan", "inf", "1e39", "x",
                                           "16", "8x8", "3/2", "0/1", "N=16", "N=x", "C=",
                                           "=", "quick", "bitonic", "nope", "0.5", ""]),
                          st.text(max_size=6))
COMMANDS = {
    "simulate": (["column", "a\x00b", "/", "nope.toml"], {"--steps": 1, "--out": 1}),
    "field": (["drop"], {"--steps": 1, "--samples": 1, "--out": 1}),
    "mesh": (["drop"], {"--steps": 1, "--samples": 1, "--iso": 1, "--method": 1,
                        "--out": 1, "--bounds": 6}),
    "render": (["drop"], {"--steps": 1, "--every": 1, "--size": 1, "--eye": 3,
                          "--method": 1, "--out": 1}),
    "run": (["TINY", "nope"], {"--profile": 1, "--set": 1, "--variants": 1, "--shard": 1,
                               "--out": 1, "--resume": 0, "--replace": 0}),
    "list": ([], {"--profile": 1}),
    "report": (["CSV", "a\x00b", "/"], {"--out": 1, "--pool-runs": 0}),
}
#: what makes a valid invocation small: few steps and samples, tiny frames
SMALL = {"--steps": "1", "--samples": "8", "--size": "16x16", "--every": "1",
         "--profile": "quick"}


@st.composite
def argument_lists(draw):
    command = draw(st.sampled_from(sorted(COMMANDS)))
    positional, options = COMMANDS[command]
    argv = [command]
    if positional and draw(st.integers(0, 4)):
        argv.append(draw(st.sampled_from(positional)))
    for option in draw(st.lists(st.sampled_from(sorted(options)), max_size=4, unique=True)):
        argv.append(option)
        for _ in range(options[option]):
            good = SMALL.get(option)
            argv.append(good if good and draw(st.booleans()) else draw(OPTION_VALUES))
    for option, value in SMALL.items():  # keep valid invocations small
        if option in options and option not in argv:
            argv += [option, value]
    return argv


@examples(100)
@given(argument_lists())
def test_any_argument_list(argv):
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        tiny = write_toml(folder / "tiny.toml", {k: v for k, v in GOOD.items()})
        csv = folder / "rows.csv"
        csv.write_text(",".join(COLUMNS) + "\n")
        argv = [str(tiny) if a == "TINY" else str(csv) if a == "CSV" else a for a in argv]
        argv = [str(folder / "out" / a) if prev == "--out" else a
                for prev, a in zip(["", *argv[:-1]], argv, strict=True)]
        cwd = os.getcwd()
        os.chdir(folder)
        try:
            event(f"{argv[0]} exit {run(argv)[0]}")
        finally:
            os.chdir(cwd)
        if (folder / "out").exists():
            assert_finite_files(folder / "out")


# --------------------------------------------------------------------------- results CSVs

CELLS = {
    "experiment": st.sampled_from(["sorting", "index_search", "frame", "nobody", "", "../x"]),
    "variant": st.sampled_from(["bitonic", "counting", "report", "best", "x"]),
    # (a device may be called "nan": tests/test_rows.py; here the report must print no NaN)
    "device": st.sampled_from(["llvmpipe", "NA", "None", "#N/A", "", "phone"]),
    "N": st.sampled_from(["16", "1024", "16.0", "big", "-3", "", "1e400"]),
    "C": st.sampled_from(["4", "8", "", "x"]),
    "S": st.sampled_from(["", "16", "1.5"]),
    "stage": st.sampled_from(["sort", "index", "frame", "field", "warp", ""]),
    "repeat": st.sampled_from(["0", "1", "2", "x", "-1", ""]),
    "ms": st.sampled_from(["1.5", "0.02", "abc", "inf", "nan", "-2", "0", "", "1e308"]),
    "profile": st.sampled_from(["quick", "default", ""]),
    "point": st.sampled_from(["p1", "p2", ""]),
    "run": st.sampled_from(["", "20260101T000000.000001Z-aa", "20270101T000000.000001Z-bb"]),
    "coverage": st.sampled_from(["", "0.9", "nan", "x"]),
}


@examples(100)
@given(st.lists(st.fixed_dictionaries(CELLS), min_size=0, max_size=12))
def test_any_results_csv(rows):
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        csv = folder / "rows.csv"
        lines = [",".join(COLUMNS)] + [",".join(row.get(c, "") for c in COLUMNS)
                                       for row in rows]
        csv.write_text("\n".join(lines) + "\n")
        run(["report", str(csv), "--out", str(folder / "out")])
        if (folder / "out").exists():
            assert_finite_files(folder / "out")


def test_the_finite_check_can_fail():
    """The NaN/inf detector finds the words a bad number prints as, and only those."""
    for text in ("a nan here", "x | inf |", "-inf", "NaN"):
        with pytest.raises(AssertionError):
            assert_finite_files(_folder_with({"x.md": text}))
    assert_finite_files(_folder_with({"x.md": "infinite nanometres, info, x1.5"}))


def _folder_with(files):
    folder = Path(tempfile.mkdtemp())
    for name, text in files.items():
        (folder / name).write_text(text)
    return folder
