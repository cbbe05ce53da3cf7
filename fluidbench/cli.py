"""The ``fluidbench`` command: thin.  It parses, calls the library, and turns library errors into
one line on stderr and exit code 2 (never a traceback).

Each subcommand is a pair: ``_args_<name>(parser)`` declares its arguments and ``_cmd_<name>(args)``
runs it; :data:`COMMANDS` lists them in the order ``--help`` shows.  A command imports the
library inside its own function, so ``--help`` or a bad argument answers without making a GL
context or loading pandas or matplotlib (the CLI is the top of the package: nothing imports
it).
"""

from __future__ import annotations

import argparse
import functools
import math
import os
import re
import signal
import sys
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from fluidbench import errors, outputs
from fluidbench.errors import DivergedError, FluidbenchError, InputError, Interrupted, one_line
from fluidbench.limits import FLOAT32_SAFE, MAX_FRAME
from fluidbench.outputs import new_folder, output_file, output_folder
from fluidbench.registry import MESH_METHODS, PROFILES


class _Help(argparse.HelpFormatter):
    """Every option's help says its default: its own words where it has them, else
    ``(default: VALUE)``."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if ("default" in text or not action.option_strings
                or action.default in (None, False, argparse.SUPPRESS)):
            return text
        return f"{text} (default: %(default)s)"


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line and exit 2 (argparse prints usage first), and
    a negative number in scientific notation (``--eye -1e3 0 0``) is a value, not an option
    (argparse's own test knows ``-5`` and ``-.5`` only)."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        kwargs.setdefault("formatter_class", _Help)
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self._negative_number_matcher = re.compile(
            r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^-(inf|infinity|nan)$", re.IGNORECASE)

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"fluidbench: {one_line(message)}\n")
        raise SystemExit(2)


def positive_int(name: str, minimum: int = 0) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer >= {minimum}, "
                                             f"got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{name} must be an integer >= {minimum}, "
                                             f"got {value}")
        return value

    return parse


def number(name: str, limit: float = FLOAT32_SAFE) -> Callable[[str], float]:
    """A finite number within +-limit (what float32 shaders and matrices can hold)."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if not math.isfinite(value) or abs(value) > limit:
            bound = f" within +-{limit:g}" if math.isfinite(limit) else ""
            raise argparse.ArgumentTypeError(f"{name} = {text} is out of range: must be a "
                                             f"finite number{bound}")
        return value

    return parse


def device_label(text: str) -> str:
    """A device label: a line of printable text (it names a figure's line and a CSV cell)."""
    if not text.strip() or len(text) > 100 or not text.isprintable() or text != text.strip():
        raise argparse.ArgumentTypeError(f"--device-label {text!r}: must be 1..100 printable "
                                         "characters on one line, without spaces around them")
    return text


def progress(total: int, desc: str):  # type: ignore[no-untyped-def]
    """Progress of ``total`` steps on stderr: a bar on a terminal, plain lines in a log
    (:mod:`fluidbench.progress`)."""
    from fluidbench.progress import Progress

    return Progress(total, desc)


def _print_timings(timings: dict[str, float], renderer: str, clock: str) -> None:
    total = sum(timings.values())
    print(f"per-stage time of the last step ({clock} clock, {renderer}):")
    for stage, ms in timings.items():
        share = 100.0 * ms / total if total else 0.0
        print(f"  {stage:<8} {ms:9.3f} ms  {share:5.1f} %")
    print(f"  {'step':<8} {total:9.3f} ms")


# --------------------------------------------------------------------------- simulate


def _args_simulate(p: argparse.ArgumentParser) -> None:
    p.add_argument("scene", nargs="?",
                   help="scene TOML file, or the name of a shipped scene (or give --from)")
    p.add_argument("--from", dest="start", metavar="STATE.npz",
                   help="continue the run that wrote STATE.npz (its scene, step and time), "
                        "exactly as if it had not stopped (default: start the SCENE afresh)")
    p.add_argument("--steps", type=positive_int("--steps"), default=100,
                   help="steps to take (default %(default)s; 0: the sort, index and density "
                        "passes of the initial state only)")
    p.add_argument("--surface", action="store_true",
                   help="also run the scene's [surface] (field and marching cubes) in its "
                        "steps, to time it; the state written is the same without it")
    p.add_argument("--every", type=positive_int("--every", 1), default=None, metavar="K",
                   help="write a state every K steps, the first before any, as "
                        "OUT/state_STEP.npz (default: only the last, to the file OUT)")
    p.add_argument("--ply", action="store_true",
                   help="write the particles as PLY point clouds (x, y, z, velocity, density, "
                        "pressure) instead of .npz; an OUT ending in .ply does too")
    _particles_arg(p)
    p.add_argument("--out", required=True,
                   help="STATE.npz (or .ply) to write; with --every a folder")


def _cmd_simulate(args: argparse.Namespace) -> int:
    from fluidbench.saved import load_state, save_points, save_state

    if (args.scene is None) == (args.start is None):
        raise InputError("simulate: give either SCENE or --from STATE.npz (exactly one)")
    snapshot = None
    if args.start is not None:
        if args.particles is not None:
            raise InputError("--particles goes with a SCENE: --from continues a state with "
                             "its own particles")
        scene, snapshot = load_state(args.start)
        inputs = [args.start]
    else:
        scene = _load_scene(args)
        inputs = [scene.source]
    if args.surface and scene.surface is None:
        raise InputError(f"--surface: {scene.source} has no [surface] table")
    ply = args.ply or Path(args.out).suffix == ".ply"
    suffix = ".ply" if ply else ".npz"
    write = save_points if ply else save_state
    if args.every is None:
        out = output_file(args.out, suffix=suffix, inputs=inputs,
                          refuse=(".npz", ".npy") if ply else (".npy",))
        return _simulate(args, scene, snapshot, write, suffix, out)
    with new_folder(args.out) as folder:
        return _simulate(args, scene, snapshot, write, suffix, folder)


def _simulate(args: argparse.Namespace, scene: Any, snapshot: Any, write: Any, suffix: str,
              out: Path) -> int:
    """simulate's run into ``out``: a file, or with --every the folder of its states."""
    from fluidbench import gl
    from fluidbench.pipeline import Simulation

    with Simulation(scene, "render" if args.surface else "force") as sim:
        if snapshot is not None:
            sim.restore(snapshot)
        first = sim.steps
        if args.every is None:
            if args.steps == 0:
                sim.prepare()
            else:
                with progress(args.steps, scene.name) as bar:
                    _advance(sim, args.steps, bar)
            write(out, sim)
            wrote = str(out)
        else:
            sim.prepare()  # the densities of the first state (its order is kept: see restore)
            paths: list[Path] = []
            with progress(args.steps, scene.name) as bar:
                try:
                    while True:
                        path = out / f"state_{sim.steps:06d}{suffix}"
                        write(path, sim)
                        paths.append(path)
                        left = first + args.steps - sim.steps
                        if left == 0:
                            break
                        _advance(sim, min(args.every, left), bar)
                except DivergedError as exc:
                    raise DivergedError(f"{exc}; {_kept_before(paths, 'state')}") from exc
            wrote = (f"{_count(len(paths), 'state')} to {out} ({paths[0].name} .. "
                     f"{paths[-1].name})")
        _print_timings(sim.timings, gl.renderer(), sim.timer.clock)
        print(f"wrote {wrote} ({_count(scene.n, 'particle')}, {_count(sim.steps, 'step')}"
              f", t = {sim.time:.4g} s)")
    return 0


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}" + ("" if n == 1 else "s")


# --------------------------------------------------------------------------- device


def _args_device(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print the report as JSON")


def _cmd_device(args: argparse.Namespace) -> int:
    from fluidbench.device import device_report, format_report

    report = device_report()
    if args.json:
        import json

        print(json.dumps(report, indent=2, default=str))
    else:
        print(format_report(report))
    return 0


# --------------------------------------------------------------------------- experiments


def _profile_arg(p: argparse.ArgumentParser) -> None:
    one = p.add_mutually_exclusive_group()  # --profile default --quick is a contradiction
    one.add_argument("--profile", choices=tuple(PROFILES), default="default",
                     help="sweep sizes: " + "; ".join(f"{c.name}, {c.help}"
                                                      for c in PROFILES.values())
                          + " (default: %(default)s)")
    for name in ("quick", "full"):
        one.add_argument(f"--{name}", dest="profile", action="store_const", const=name,
                         help=f"the same as --profile {name}")


def _args_list(p: argparse.ArgumentParser) -> None:
    p.add_argument("--profile", choices=tuple(PROFILES), default="default",
                   help="the profile whose sweeps are listed")


def _describe(exp, name: str, title: str, profile: str) -> None:  # type: ignore[no-untyped-def]
    """An experiment's lines in ``fluidbench list``."""
    settings = exp.profiles.get(profile)
    sweep = settings.sweep if settings else {}
    print(f"  {name:<20} {title}")
    print(f"  {'':<20} variants: {', '.join(exp.variants)} "
          f"(available: {', '.join(exp.family.variants)}); stages: {', '.join(exp.stages)}")
    fixed = ", ".join(f"{k}={v}" for k, v in exp.parameters.items())
    swept = ", ".join(f"{k}={','.join(map(str, v))}" for k, v in sweep.items())
    for extra in settings.also if settings else ():
        swept += " + " + ", ".join(f"{k}={','.join(map(str, v))}" for k, v in extra.items())
    print(f"  {'':<20} {profile} sweep: {swept or '-'}; fixed: {fixed or '-'}; "
          f"{len(exp.points(profile)) if settings else 0} points")


def _cmd_list(args: argparse.Namespace) -> int:
    from fluidbench.bench import catalog, experiment
    from fluidbench.bench.peers import experiment as peers
    from fluidbench.scene import shipped_scenes

    print("experiments (fluidbench run NAME):")
    for exp in experiment.load_all():
        _describe(exp, exp.name, f"{exp.title} (report section {exp.section})", args.profile)
    missing = peers.extra_installed()
    extra = (f"; the peers extra is not installed ({', '.join(missing)} missing): pip install "
             "'fluidbench[peers]'" if missing else "")
    print(f"  {peers.NAME:<20} fluidbench against the tools you know, three works in one run"
          f"{extra}")
    for work, exp in peers.load().items():
        _describe(exp, f"  {work}", exp.title, args.profile)
    print("parameters (--set KEY=VALUE, a comma-separated VALUE replaces a sweep axis):")
    seen: set[tuple[str, str]] = set()
    for family in catalog.FAMILIES.values():
        for param in family.params.values():
            if (param.name, param.help) not in seen:
                seen.add((param.name, param.help))
                print(f"  {param.name:<8} {param.help}")
    print(f"scenes: {', '.join(shipped_scenes())}")
    return 0


def _args_run(p: argparse.ArgumentParser) -> None:
    p.add_argument("experiment", help="an experiment name (fluidbench list), peers (the tools "
                                      "you know; needs the peers extra) or a .toml file")
    _profile_arg(p)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="change a parameter or replace a sweep axis (N=1024,4096; "
                        "scene=PATH.toml runs your own scene; default: none)")
    p.add_argument("--variants", help="comma-separated variants to measure (default: the "
                                      "experiment's)")
    p.add_argument("--device-label", type=device_label,
                   help="the device column (default: from the renderer)")
    p.add_argument("--resume", action="store_true",
                   help="skip points this device already measured completely with this "
                        "profile")
    p.add_argument("--replace", action="store_true",
                   help="drop this device's earlier rows of each point as it is measured "
                        "again (without it a run adds a new run beside the old ones)")
    p.add_argument("--shard", default="0/1", metavar="K/M",
                   help="run every M-th sweep point starting at K (0 <= K < M)")
    p.add_argument("--out", default="reports", help="output folder (default reports/)")


def _run_one(name: str, args: argparse.Namespace, run_id: str | None = None) -> None:
    from fluidbench.bench import experiment, harness

    overrides = experiment.parse_set(getattr(args, "set", []))
    given = getattr(args, "variants", None)
    if given is not None and not given.strip():
        raise InputError("--variants: empty; name one variant or more, comma-separated "
                         "(fluidbench list shows them), or leave it out")
    variants = given.split(",") if given else None
    shard = harness.parse_shard(getattr(args, "shard", "0/1"))
    resume = getattr(args, "resume", False)
    replace = getattr(args, "replace", False)
    out = output_folder(args.out)
    if name == "peers":  # three sweeps (grid, step, mesh), defined in experiments/peers/
        from fluidbench.bench.peers import experiment as peers

        runs = peers.run(args.profile, out, overrides, variants, args.device_label,
                         resume, shard, replace=replace, run_id=run_id)
    else:
        runs = [harness.run(experiment.load(name), args.profile, out, overrides,
                            variants, args.device_label, resume, shard, replace=replace,
                            run_id=run_id)]
    for result in runs:
        skipped = f", {len(result.skipped)} already there" if result.skipped else ""
        failed = (f", {len(result.failed)} without a time (see warnings)"
                  if result.failed else "")
        print(f"{result.path.stem}: {len(result.measured)} points in {result.seconds:.1f} s"
              f"{skipped}{failed} -> {result.path}")


def _cmd_run(args: argparse.Namespace) -> int:
    _run_one(args.experiment, args)
    return 0


def _args_plot(p: argparse.ArgumentParser) -> None:
    p.add_argument("csv", nargs="*", help="results CSVs, merged (default: OUT/data/*.csv)")
    p.add_argument("--out", default="reports", help="output folder (default reports/)")
    p.add_argument("--pool-runs", action="store_true",
                   help="pool every run's repetitions of a point (default: its newest run)")


def _csvs(args: argparse.Namespace) -> list[Path]:
    from fluidbench.bench import report

    paths = [Path(p) for p in args.csv] or report.default_csvs(Path(args.out))
    if not paths:
        raise InputError(f"no results CSVs given and none under {Path(args.out) / 'data'}")
    return paths


def _cmd_plot(args: argparse.Namespace) -> int:
    from fluidbench.bench import report

    paths = _csvs(args)
    written = report.plot(paths, output_folder(args.out), args.pool_runs)
    print(f"wrote {len(written)} figures and tables under {args.out}")
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    from fluidbench.bench import report

    paths = _csvs(args)
    print(f"wrote {report.build(paths, output_folder(args.out), args.pool_runs)}")
    return 0


def _args_reproduce(p: argparse.ArgumentParser) -> None:
    _profile_arg(p)
    p.add_argument("--device-label", type=device_label,
                   help="the device column (default: from the renderer)")
    p.add_argument("--resume", action="store_true",
                   help="skip points this device already measured with this profile")
    p.add_argument("--replace", action="store_true",
                   help="drop this device's earlier rows of the points measured again")
    p.add_argument("--out", default="reports", help="output folder (default reports/)")
    p.add_argument("--browser", choices=("auto", "yes", "no"), default="auto",
                   help="also run the browser experiments in this machine's headless Chromium "
                        "(WebGL2), its rows beside the native ones: auto where Chromium and "
                        "Playwright are installed (default auto)")
    p.add_argument("--chromium", default=None,
                   help="the Chromium to drive (default /usr/bin/chromium)")


def _cmd_reproduce(args: argparse.Namespace) -> int:
    import time

    from fluidbench.bench import experiment, report
    from fluidbench.bench.peers.experiment import EXTRA_PACKAGES, extra_installed
    from fluidbench.bench.results import new_run_id

    out = output_folder(args.out)
    browser = _browser_wanted(args)  # before anything runs: --browser yes may be refused
    start = time.perf_counter()
    _tune_first(args.profile, out)
    run_id = new_run_id()  # one run of the whole suite: every experiment's rows share it
    for name in experiment.names():
        _run_one(name, args, run_id)
    missing = extra_installed()
    if len(missing) == len(EXTRA_PACKAGES):
        print("peers: skipped, the peers extra is not installed (pip install -e '.[peers]')")
    else:
        if missing:
            print(f"peers: {', '.join(missing)} not installed; those tools get a note")
        _run_one("peers", args, run_id)
    failed = _browser_part(args, browser) if browser else 0
    path = report.build(report.default_csvs(Path(args.out)), Path(args.out))
    print(f"wrote {path} ({time.perf_counter() - start:.0f} s in all, run {run_id})")
    if failed:
        print("browser: the page stopped (above); REPORT.md has the native rows and the rows "
              "the browser stored before it stopped", file=sys.stderr)
    return failed


def _browser_part(args: argparse.Namespace, chromium: str) -> int:
    """``fluidbench serve --headless`` in a process of its own (a GL context of its own, made
    on its jobs' thread), its progress on this terminal; its exit status."""
    import subprocess

    print("browser: the browser experiments in headless Chromium (WebGL2)", flush=True)
    command = [sys.executable, "-m", "fluidbench.cli", "serve", "--headless", "--port", "0",
               "--profile", args.profile, "--out", str(args.out), "--chromium", chromium]
    return subprocess.call(command + (["--resume"] if args.resume else []))


def _browser_wanted(args: argparse.Namespace) -> str | None:
    """The Chromium that runs the browser experiments after the native ones, or None (one
    line says why; ``--browser yes`` where it cannot run is refused before anything runs)."""
    from fluidbench.web import headless

    chromium = args.chromium or headless.CHROMIUM
    why = "--browser no" if args.browser == "no" else headless.unavailable(chromium)
    if why is None:
        return chromium
    if args.browser == "yes":
        raise InputError(f"--browser yes: {why}")
    print(f"browser: skipped ({why}); the native rows stand alone")
    return None


def _tune_first(profile: str, out: Path) -> None:
    """Where this device has no tuning yet, ``best`` is measured first, at the frame
    experiment's largest point of the profile (and the tuning kept beside the rows)."""
    from fluidbench import tune
    from fluidbench.bench import experiment
    from fluidbench.scene import Scene
    from fluidbench.surface import surface_scene

    if tune.best()[1] == "tuned":
        print(f"best: as tuned on this device ({tune.cache_path()})")
        return
    points = experiment.load("frame").points(profile)
    n = max(int(p.values["N"]) for p in points)
    samples = max(int(p.values["S"]) for p in points)
    name = str(points[-1].values["scene"])
    print(f"best: tuning it on this device first (fluidbench tune {name} --particles {n} "
          f"--samples {samples} --steps 3)")
    tuning = tune.tune(surface_scene(Scene.load(name).scaled(n), samples), steps=3)
    tune.write(tuning, tune.cache_path())
    tune.write(tuning, out / "tuned.toml")
    print(f"best: {tune.describe(tuning.choice)}")


# --------------------------------------------------------------------------- field, mesh, render


def _method(text: str) -> str:
    if text not in tuple(MESH_METHODS):
        raise argparse.ArgumentTypeError(f"--method {text!r} is not one of "
                                         f"{', '.join(tuple(MESH_METHODS))}")
    return text


def _size(text: str) -> tuple[int, int]:
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--size must be WxH (e.g. 640x480), "
                                         f"got {text!r}") from None
    if not (1 <= width <= MAX_FRAME and 1 <= height <= MAX_FRAME):
        raise argparse.ArgumentTypeError(f"--size {text}: width and height must be "
                                         f"1..{MAX_FRAME}")
    return width, height


def _particles_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--particles", type=positive_int("--particles", 2), default=None,
                   metavar="N", help="scale the scene to about N particles: spacing, h, the "
                                     "cells and dt shrink together (default: the scene's own)")


def _load_scene(args: argparse.Namespace):  # type: ignore[no-untyped-def]
    """The command's scene, scaled to ``--particles`` N when given."""
    from fluidbench.scene import ScaleError, Scene

    scene = Scene.load(args.scene)
    if args.particles is not None:
        if scene.raw.get("particles"):
            raise InputError(f"--particles {args.particles}: {scene.source} places particles "
                             "one by one ([[particles]]); only [[fluid]] boxes can be scaled")
        try:
            scene = scene.scaled(args.particles)
        except ScaleError as exc:
            raise InputError(f"--particles {args.particles}: must be at least {exc.least} "
                             f"for {scene.source}, which then holds {exc.fewest} particles (at "
                             f"{args.particles}: {exc.reason})") from exc
    return scene


def _surface_args(p: argparse.ArgumentParser, scene_required: bool = True) -> None:
    p.add_argument("scene", nargs=None if scene_required else "?",
                   help="scene TOML file, or the name of a shipped scene")
    p.add_argument("--steps", type=positive_int("--steps"), default=0,
                   help="simulation steps before the surface is taken (default %(default)s)")
    _particles_arg(p)
    p.add_argument("--samples", type=positive_int("--samples", 2), default=None,
                   help="S samples per axis (default: the scene's [surface] samples)")


def _surface_simulation(args: argparse.Namespace, upto: str,  # type: ignore[no-untyped-def]
                        method: str | None = None):
    """A Simulation of the scene built up to the stage ``upto``, whose surface runs only when
    asked (``prepare``)."""
    from fluidbench.pipeline import Simulation
    from fluidbench.surface import surface_scene

    scene = surface_scene(_load_scene(args), args.samples, method)
    sim = Simulation(scene, upto)
    assert sim.surface is not None
    sim.surface.every = 0
    return sim


def _advance(sim, steps: int, bar) -> None:  # type: ignore[no-untyped-def]
    chunk = max(1, steps // 100)
    done = 0
    while done < steps:
        k = min(chunk, steps - done)
        sim.step(k)
        done += k
        bar.update(k)


def _scene_source(name: str) -> str:
    from fluidbench.scene import resolve

    return str(resolve(name))


def _args_field(p: argparse.ArgumentParser) -> None:
    _surface_args(p)
    p.add_argument("--out", required=True,
                   help="FIELD.npz: phi float32 (S, S, S), [i, j, k] = (x, y, z), with its "
                        "bounds lo, hi, its iso and what made it; FIELD.npy: the array alone")


def _cmd_field(args: argparse.Namespace) -> int:
    from fluidbench import gl
    from fluidbench.saved import save_field

    out = output_file(args.out, suffix=".npz", inputs=[_scene_source(args.scene)])
    with _surface_simulation(args, "field") as sim:
        with progress(args.steps, sim.scene.name) as bar:
            _advance(sim, args.steps, bar)
        sim.prepare()
        values = sim.field()
        save_field(out, values, sim.gpu.grid, sim.surface.iso, sim)
        _print_timings(sim.timings, gl.renderer(), sim.timer.clock)
        print(f"wrote {out} (S = {values.shape[0]}, phi in [{values.min():.4g}, "
              f"{values.max():.4g}], {_count(sim.steps, 'step')})")
    return 0


def _args_mesh(p: argparse.ArgumentParser) -> None:
    _surface_args(p, scene_required=False)
    p.add_argument("--field", help="FIELD.npz (or a float (S, S, S) .npy) instead of a scene "
                                   "(default: the SCENE's own field)")
    p.add_argument("--iso", type=number("--iso", math.inf), default=None,
                   help="iso value (default: the scene's, or the FIELD.npz's; required with "
                        "a .npy)")
    p.add_argument("--bounds", type=number("--bounds"), nargs=6,
                   metavar=("X0", "Y0", "Z0", "X1", "Y1", "Z1"),
                   help="with --field: where samples (0,0,0) and (S-1,S-1,S-1) lie (default: "
                        "the FIELD.npz's, or the unit cube for a .npy)")
    p.add_argument("--method", type=_method, default=None,
                   help=f"{' | '.join(tuple(MESH_METHODS))} (default: the scene's, or classic)")
    p.add_argument("--open", action="store_true",
                   help="plain marching cubes, open where the fluid meets the field's border "
                        "(default: closed there, as a scene's surface is, every edge shared "
                        "by two triangles)")
    p.add_argument("--out", required=True, help="MESH.ply to write")


def _cmd_mesh(args: argparse.Namespace) -> int:
    from fluidbench.saved import load_field
    from fluidbench.stages.mesh import check_iso
    from fluidbench.surface import mesh_of_volume, warn_if_empty, write_mesh

    if (args.scene is None) == (args.field is None):
        raise InputError("mesh: give either SCENE or --field FIELD.npz (exactly one)")
    if args.field is not None:
        if args.steps or args.samples:
            raise InputError("--steps and --samples need a SCENE, not --field")
        out = output_file(args.out, suffix=".ply", inputs=[args.field], refuse=(".npz", ".npy"))
        field = load_field(args.field)
        if args.iso is None and field.iso is None:
            raise InputError(f"--iso is required with --field {args.field} (a .npy holds no "
                             "iso value)")
        iso = check_iso(args.iso if args.iso is not None else field.iso)
        values = field.values
        bounds = ((args.bounds[:3], args.bounds[3:]) if args.bounds is not None
                  else field.bounds or ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0)))
        method = args.method or "classic"
        mesh = mesh_of_volume(values, iso, method, bounds, closed=not args.open)
        source = f"{args.field} iso {iso:g}"
    else:
        if args.bounds is not None:
            raise InputError("--bounds goes with --field (a scene's surface spans its domain)")
        out = output_file(args.out, suffix=".ply", inputs=[_scene_source(args.scene)],
                          refuse=(".npz", ".npy"))
        with _surface_simulation(args, "mesh", args.method) as sim:
            if args.iso is not None:
                sim.surface.iso = check_iso(args.iso)
            sim.surface.mesher.closed = not args.open
            with progress(args.steps, sim.scene.name) as bar:
                _advance(sim, args.steps, bar)
            sim.prepare()
            mesh = sim.mesh()
            values, iso = sim.field(), sim.surface.iso
            method = sim.scene.surface.method
            source = (f"{sim.scene.name} after {_count(sim.steps, 'step')}, "
                      f"S {sim.gpu.grid.samples}, "
                      f"iso {iso:g}")
    warn_if_empty(mesh, values, iso)
    write_mesh(mesh, out, f"fluidbench marching cubes ({method}"
                          f"{', open' if args.open else ''}): {source}")
    print(f"wrote {out} ({mesh.n_triangles} triangles, {len(mesh.vertices)} vertices, "
          f"method {method}, {'open' if args.open else 'closed'} at the border)")
    return 0


def _args_render(p: argparse.ArgumentParser) -> None:
    _surface_args(p)
    p.set_defaults(steps=100)
    p.add_argument("--every", type=positive_int("--every", 1), default=10,
                   help="steps between frames (default %(default)s)")
    p.add_argument("--out", required=True, help="folder for frame_STEP.png")
    p.add_argument("--video", help="also write FILE.mp4 (needs the video extra; default: none)")
    p.add_argument("--fps", type=positive_int("--fps", 1), default=30,
                   help="the video's frames per second (default %(default)s)")
    p.add_argument("--size", type=_size, default=None, help="WxH (default: the scene camera's)")
    p.add_argument("--eye", type=number("--eye", FLOAT32_SAFE**0.5), nargs=3,
                   metavar=("X", "Y", "Z"), help="camera position (default: the scene's)")
    p.add_argument("--target", type=number("--target", FLOAT32_SAFE**0.5), nargs=3,
                   metavar=("X", "Y", "Z"),
                   help="point the camera looks at (default: the scene's)")
    p.add_argument("--points", action="store_true",
                   help="draw the particles as points too (default: as the scene's camera "
                        "says; a scene without [surface] draws them always)")
    p.add_argument("--colour-by", choices=("speed", "density", "pressure"), default=None,
                   help="colour the particles by this, with a colour bar (default: one "
                        "colour); implies --points")
    p.add_argument("--range", type=number("--range"), nargs=2, metavar=("LO", "HI"),
                   default=None, help="the values at the colour map's ends (default: speed "
                                      "0..sqrt(2 g H), density rho0 -+2 %%, pressure "
                                      "0..rho0 g H, H the domain's height)")
    p.add_argument("--overlay", action="store_true",
                   help="write the step and the simulated time into each frame (default: "
                        "none)")
    p.add_argument("--no-tank", dest="tank", action="store_false",
                   help="leave out the domain's edges and floor (default: drawn)")
    p.add_argument("--method", type=_method, default=None,
                   help="marching-cubes form (default: the scene's)")
    p.add_argument("--mesh-every", type=positive_int("--mesh-every", 1), default=None,
                   metavar="K", help="also write the mesh every K steps (a multiple of "
                                     "--every) as OUT/mesh_STEP.ply (default: none)")


def _cmd_render(args: argparse.Namespace) -> int:
    from fluidbench.surface import surface_scene

    if args.mesh_every is not None and args.mesh_every % args.every:
        raise InputError(f"--mesh-every {args.mesh_every}: must be a multiple of --every "
                         f"{args.every} (a mesh is taken from a drawn frame's state)")
    if args.range is not None and not args.range[0] < args.range[1]:
        raise InputError(f"--range {args.range[0]:g} {args.range[1]:g}: LO must be below HI")
    if args.range is not None and args.colour_by is None:
        raise InputError("--range goes with --colour-by")
    scene = _load_scene(args)
    particles_only = scene.surface is None and args.samples is None
    if particles_only and (args.method or args.mesh_every):
        raise InputError(f"--method and --mesh-every need a surface: {scene.source} has no "
                         "[surface] table (add one, or give --samples S)")
    if not particles_only:
        scene = surface_scene(scene, args.samples, args.method)
    width, height = args.size or scene.camera.size
    if args.video and (width % 2 or height % 2):
        raise InputError(f"--video: the frame size {width}x{height} must be even in both "
                         "(H.264's 4:2:0 colour); give --size with even numbers")
    if args.video:
        out_video = output_file(args.video, "--video", suffix=".mp4")
    with new_folder(args.out) as folder:
        return _render(args, scene, particles_only, folder, out_video if args.video else None)


def _render(args: argparse.Namespace, scene: Any, particles_only: bool, folder: Path,
            out_video: Path | None) -> int:
    """render's frames into ``folder`` (and ``out_video``)."""
    from fluidbench.pipeline import Simulation
    from fluidbench.stages.render import COLOUR_BY, Renderer, annotate, save_png, video_writer
    from fluidbench.surface import write_mesh

    video = None
    with Simulation(scene, "render") as sim:
        if sim.surface is not None:
            sim.surface.every = 0
        points = args.points or particles_only or args.colour_by is not None
        sim.use_renderer(Renderer(sim.scene, args.size, args.eye, args.target,
                                  True if points else None, args.colour_by,
                                  tuple(args.range) if args.range else None, args.tank))
        bar_of = None
        if args.colour_by is not None:
            low, high = sim.renderer.range
            bar_of = (f"{args.colour_by} ({COLOUR_BY[args.colour_by][1]})", low, high)
        if args.video:
            video = video_writer(out_video, args.fps)
        frames: list[Path] = []
        try:
            with progress(args.steps, sim.scene.name) as bar:
                try:
                    while True:
                        sim.prepare()
                        text = (f"step {sim.steps}  t = {sim.time:.4f} s" if args.overlay
                                else None)
                        image = annotate(sim.image(), text, bar_of)
                        path = folder / f"frame_{sim.steps:06d}.png"
                        save_png(image, path)
                        frames.append(path)
                        if args.mesh_every and sim.steps % args.mesh_every == 0:
                            write_mesh(sim.mesh(), folder / f"mesh_{sim.steps:06d}.ply",
                                       f"fluidbench marching cubes of {sim.scene.name}, "
                                       f"step {sim.steps}")
                        if video is not None:
                            video.append(image)
                        if sim.steps + args.every > args.steps:
                            break
                        _advance(sim, args.every, bar)
                except DivergedError as exc:
                    raise DivergedError(f"{exc}; {_kept_before(frames, 'frame', 'drawn')}") from exc
            if video is not None:
                video.finish()
        finally:
            if video is not None:
                video.abort()
    print(f"wrote {_count(len(frames), 'frame')} to {folder}"
          + (f" and {out_video}" if video else ""))
    return 0


def _kept_before(paths: list[Path], noun: str, verb: str = "written") -> str:
    """What a render or a simulate --every that diverged leaves: the frames or states of the
    steps before the bound broke (each of a state checked against it), and no video."""
    if not paths:
        return f"no {noun} was written"
    if len(paths) == 1:
        return f"kept the one {noun} {verb} before it (of a state within the bound): {paths[0]}"
    return (f"kept the {len(paths)} {noun}s {verb} before it (each of a state within the "
            f"bound): {paths[0].name} .. {paths[-1].name} in {paths[0].parent}")


# --------------------------------------------------------------------------- serve


def _args_serve(p: argparse.ArgumentParser) -> None:
    p.add_argument("--host", default="127.0.0.1",
                   help="address to listen on (default 127.0.0.1, this machine only; 0.0.0.0: "
                        "every network, for a phone on this one)")
    p.add_argument("--port", type=positive_int("--port"), default=8000,
                   help="port (default 8000; 0 picks a free one)")
    _profile_arg(p)
    p.add_argument("--device-label", type=device_label,
                   help="the device column of every row (default: the GPU name the browser "
                        "gives)")
    p.add_argument("--resume", action="store_true",
                   help="the page skips points this device already measured completely with "
                        "this profile")
    p.add_argument("--out", default="reports", help="output folder (default reports/)")
    p.add_argument("--headless", action="store_true",
                   help="this machine's headless Chromium runs the page; exits once every row "
                        "is stored")
    p.add_argument("--chromium", default=None,
                   help="with --headless: the Chromium to drive (default /usr/bin/chromium)")


#: Progress lines of the long-running commands, flushed as they are said.
say = functools.partial(print, flush=True)


def _cmd_serve(args: argparse.Namespace) -> int:
    from fluidbench.web import headless, server

    chromium = args.chromium or headless.CHROMIUM
    if args.chromium is not None and not args.headless:
        raise InputError("--chromium goes with --headless (without it the page waits for "
                         "a browser you open)")
    if args.headless and (why := headless.unavailable(chromium)):
        raise InputError(f"--headless: {why}")
    if args.headless:
        _serve_headless(args.out, args.profile, chromium, args.device_label, args.resume,
                        args.host, args.port)
        return 0
    app = server.Server(server.native_source(), args.out, args.profile, args.host, args.port,
                        args.device_label, args.resume, log=say)
    _say_jobs(app, args.profile)
    try:
        if app.host in ("0.0.0.0", ""):
            addresses = server.lan_addresses()
            say(f"listening on every network, port {app.port}")
            for address in addresses:
                say(f"  on a phone on this network open http://{address}:{app.port}/")
            if addresses:
                say(server.qr_text(f"http://{addresses[0]}:{app.port}/"))
            else:
                say(f"  (this machine's address could not be read: open http://ITS-ADDRESS:"
                    f"{app.port}/)")
        else:
            say(f"open {app.url} in a browser with WebGL2 and press Run")
        say("Ctrl-C stops the server")
        app.serve_forever()
        return 0
    finally:
        app.stop()
        say(f"stored {app.stored_rows} rows in {app.stored_batches} batches")


def _say_jobs(app: Any, profile: str) -> None:
    """What the page will run: the jobs, those without a time and why, the browser cap."""
    from fluidbench.web import jobs as records
    from fluidbench.web import server

    jobs = [job for job in app.jobs if job["id"] != server.PREVIEW]
    webgl2 = sum(job["reason"].startswith(records.UNAVAILABLE) for job in jobs)
    others = sum(not job["available"] for job in jobs) - webgl2
    notes = []
    if webgl2:
        notes.append(f"{webgl2} {records.UNAVAILABLE}")
    if others:
        notes.append(f"{others} not run for another reason (see their notes)")
    say(f"{len(jobs)} jobs of profile {profile}"
        + (f" ({', '.join(notes)}: posted with a note)" if notes else "")
        + f"; rows go to {app.out / 'data'}")
    for config in sorted({str(job["columns"]["config"]) for job in jobs
                          if "config" in job["columns"] and job["experiment"] != records.TUNE}):
        say(f"every row's config: {config}")


def _serve_headless(out: str, profile: str, chromium: str, device_label: str | None,
                    resume: bool, host: str = "127.0.0.1", port: int = 0) -> None:
    """The server and this machine's headless Chromium running its page to the end."""
    from fluidbench.web import headless, server

    app = server.Server(server.native_source(), out, profile, host, port, device_label, resume,
                        log=None)
    _say_jobs(app, profile)
    try:
        app.start()
        say(f"headless Chromium runs {app.url}")
        page = headless.run(app.url, chromium, on_line=say)
        if app.stored_rows != page.rows:
            raise headless.PageError(f"the page posted {page.rows} rows, the server stored "
                                     f"{app.stored_rows}")
        failed = f", {page.failed} jobs without a time (see notes)" if page.failed else ""
        say(f"stored {app.stored_rows} rows in {app.stored_batches} batches from "
            f"{page.device}{failed}")
    finally:
        app.stop()


# --------------------------------------------------------------------------- tune


def _args_tune(p: argparse.ArgumentParser) -> None:
    p.add_argument("scene", nargs="?", default="dam-break",
                   help="scene TOML file or shipped scene (default dam-break)")
    _particles_arg(p)
    p.add_argument("--samples", type=positive_int("--samples", 2), default=None,
                   help="S field samples per axis (default: the scene's)")
    p.add_argument("--steps", type=positive_int("--steps", 1), default=5,
                   help="timed frames per combination, after 2 warm-up frames (default 5)")
    p.add_argument("--out", default=None,
                   help="also write the tuning to this TOML file (default: the user cache "
                        "only)")


def _cmd_tune(args: argparse.Namespace) -> int:
    from fluidbench import gl, tune
    from fluidbench.surface import surface_scene

    scene = surface_scene(_load_scene(args), args.samples)
    out = output_file(args.out, suffix=".toml") if args.out else None
    cache = tune.cache_path()
    combos = len(tune.combinations())
    layouts = sum(len(values) - 1 for values in tune.LAYOUTS.values())
    print(f"timing {combos} pipelines, then {layouts} layouts on the fastest, {args.steps} "
          f"frames each, of {scene.name} (N = {scene.n}, S = {scene.surface.samples}) on "
          f"{gl.renderer()}")

    def said(trial: tune.Trial) -> None:
        text = trial.error or f"{trial.frame:9.2f} ms a frame"
        print(f"  {tune.describe(trial.config):<58} {text}")

    tuning = tune.tune(scene, steps=args.steps, progress=said)
    print(f"fastest: {tune.describe(tuning.choice)} "
          f"({min(t.frame for t in tuning.trials):.2f} ms a frame)")
    for stage, (config, ms) in tuning.fastest_per_stage().items():
        print(f"  {stage:<8} fastest {ms:8.3f} ms with {config}")
    tune.write(tuning, cache)
    written = [cache]
    if out is not None:
        written.append(tune.write(tuning, out))
    print("wrote " + ", ".join(str(p) for p in written) + " (best variants now use it here)")
    return 0


COMMANDS: dict[str, tuple[str, Callable[[argparse.ArgumentParser], None],
                          Callable[[argparse.Namespace], int]]] = {
    "simulate": ("run a scene and write its final state", _args_simulate, _cmd_simulate),
    "field": ("the scalar field of a scene after K steps, as FIELD.npz (or .npy)", _args_field,
              _cmd_field),
    "mesh": ("the marching-cubes surface of a scene or a FIELD.npz, as PLY", _args_mesh,
             _cmd_mesh),
    "render": ("frames of a simulation's surface as PNG (and a video)", _args_render,
               _cmd_render),
    "device": ("the GL device, its limits, and whether it meets the GLES 3.2 minimums",
               _args_device, _cmd_device),
    "list": ("the experiments, their parameters and sweeps, and the scenes", _args_list,
             _cmd_list),
    "run": ("run one experiment's sweep and append its rows to OUT/data/EXPERIMENT.csv",
            _args_run, _cmd_run),
    "plot": ("figures and tables from results CSVs (several devices or shards merge)",
             _args_plot, _cmd_plot),
    "report": ("figures, tables and REPORT.md from results CSVs", _args_plot, _cmd_report),
    "reproduce": ("run every experiment, then write the report", _args_reproduce,
                  _cmd_reproduce),
    "serve": ("serve the page that runs the jobs in a browser (a phone's) and stores its rows",
              _args_serve, _cmd_serve),
    "tune": ("time every pipeline with the same results on this device and keep the fastest "
             "as best", _args_tune, _cmd_tune),
}


DESCRIPTION = ("The report \"Fluid Simulation on Mobile GPU\" (Das & Jangley 2016) as a "
               "benchmark suite: simulate a scene on the GPU, extract and render its surface, "
               "run the report's experiments and their figures, measure a phone's browser.")
EPILOG = ("fluidbench COMMAND --help says more.  Exit codes: 0 done, 2 bad input or an output "
          "that cannot be written (one line on stderr), 130 interrupted, 143 terminated; what "
          "was written whole before then is kept.")


def version() -> str:
    """The package's version and the commit of the checkout it runs from (``unknown`` for
    an installed wheel)."""
    from fluidbench import __version__
    from fluidbench.bench.results import commit

    return f"fluidbench {__version__} (commit {commit()})"


class _Version(argparse.Action):
    """``--version``, computed only when asked (it runs git)."""

    def __init__(self, option_strings: Sequence[str], dest: str, **kwargs: object) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS,
                         help="print the version and the source commit, and exit")

    def __call__(self, parser: argparse.ArgumentParser, *args: object) -> None:
        print(version())
        parser.exit()


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="fluidbench", description=DESCRIPTION, epilog=EPILOG)
    parser.add_argument("--version", action=_Version)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name, (help_text, add_arguments, _) in COMMANDS.items():
        add_arguments(sub.add_parser(name, help=help_text, description=help_text))
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Exit codes: 0 done, 2 bad input (or an output that cannot be written), 130 interrupted
    (SIGINT), 143 terminated (SIGTERM, handled like SIGINT); a message is one line."""
    parser = build_parser()
    if not (sys.argv[1:] if argv is None else argv):  # no command: what there is to run
        sys.stderr.write(parser.format_help())
        return 2
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # a usage error (one line, see _Parser) or --help
        return exc.code if isinstance(exc.code, int) else 2
    warnings.simplefilter("once")
    # Python's own default: an unclosed file is for a library's developers (a failed ffmpeg
    # leaves its pipe to the collector), not a line for the user
    warnings.simplefilter("ignore", ResourceWarning)
    shown = warnings.showwarning
    warnings.showwarning = _one_line_warning
    previous = signal.signal(signal.SIGTERM, errors.interrupt)
    # SIGINT likewise, unless whoever called main installed a handler of their own
    keyboard = signal.getsignal(signal.SIGINT)
    if keyboard is signal.default_int_handler:
        signal.signal(signal.SIGINT, errors.interrupt)
    errors.forget_interrupts()
    outputs.written.clear()
    _pending.clear()
    _said.clear()
    try:
        code = COMMANDS[args.command][2](args)
        _flush_warnings()
        return code
    except FluidbenchError as exc:
        _error(one_line(str(exc)))
        return 2
    except BrokenPipeError:  # ``fluidbench list | head``: the reader has what it wanted
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # so the exit's own flush fails no more
        return 141  # 128 + SIGPIPE, as a shell reports a command its pipe stopped
    except OSError as exc:  # an output the checks could not foresee (a disk filling up)
        where = f" {exc.filename}" if exc.filename else ""
        _error(one_line(f"cannot write{where}: {exc.strerror or exc}"))
        return 2
    except (KeyboardInterrupt, Interrupted) as exc:
        code = 143 if isinstance(exc, Interrupted) else 130
        _flush_warnings()
        sys.stderr.write(f"fluidbench: interrupted; {one_line(_kept())}\n")
        return code
    finally:
        signal.signal(signal.SIGTERM, previous)
        if keyboard is signal.default_int_handler:
            signal.signal(signal.SIGINT, keyboard)
        warnings.showwarning = shown


def _kept() -> str:
    """What an interrupted command leaves: the files it finished writing, whole."""
    kept = list(dict.fromkeys(str(p) for p in outputs.written))
    if not kept:
        return "nothing was written"
    shown = ", ".join(kept[:3]) + (f" and {len(kept) - 3} more" if len(kept) > 3 else "")
    return f"kept what was written whole: {shown}"


#: Warnings not yet shown: until a command has written a result, they wait, so that input it
#: then refuses is one line (the error's) and not the warnings that led up to it.
_pending: list[str] = []
_said: set[str] = set()


def _one_line_warning(message, category, filename, lineno, file=None, line=None):  # type: ignore
    line = f"fluidbench: warning: {one_line(str(message) or category.__name__)}\n"
    if line in _said:  # the same warning from a second place (a report and its figures)
        return
    _said.add(line)
    _pending.append(line)
    if outputs.written:  # work is under way (a sweep's points): say it as it happens
        _flush_warnings()


def _flush_warnings() -> None:
    for text in _pending:
        sys.stderr.write(text)
    _pending.clear()


def _error(message: str) -> None:
    """The one line of a command that stops with exit 2; the warnings before it are shown
    only when the command had already written results (they may explain those)."""
    if outputs.written:
        _flush_warnings()
    _pending.clear()
    sys.stderr.write(f"fluidbench: {message}\n")


if __name__ == "__main__":
    raise SystemExit(main())
