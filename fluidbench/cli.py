"""The ``fluidbench`` command: thin.  It parses, calls the library, and turns library errors into
one line on stderr and exit code 2 (never a traceback).

Each subcommand is a pair: ``_args_<name>(parser)`` declares its arguments and ``_cmd_<name>(args)``
runs it; :data:`COMMANDS` lists them in the order ``--help`` shows.
"""

from __future__ import annotations

import argparse
import os
import sys
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from fluidbench.errors import FluidbenchError, InputError


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line and exit 2 (argparse prints usage first)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"fluidbench: {message}\n")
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


def writable(path: str) -> Path:
    """An output path whose folder exists or can be made; checked before any work is done."""
    out = Path(path)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"--out {path}: cannot create folder {out.parent} ({exc.strerror})") from exc
    if out.is_dir():
        raise InputError(f"--out {path}: is a folder, expected a file path")
    target = out if out.exists() else out.parent
    if not os.access(target, os.W_OK):
        raise InputError(f"--out {path}: not writable")
    return out


def progress(total: int, desc: str):  # type: ignore[no-untyped-def]
    """A progress bar on stderr, only when stderr is a terminal or the run is long."""
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="step", leave=False,
                disable=total < 50 and not sys.stderr.isatty(), file=sys.stderr)


def _print_timings(timings: dict[str, float], renderer: str, clock: str) -> None:
    total = sum(timings.values())
    print(f"per-stage time of the last step ({clock} clock, {renderer}):")
    for stage, ms in timings.items():
        share = 100.0 * ms / total if total else 0.0
        print(f"  {stage:<8} {ms:9.3f} ms  {share:5.1f} %")
    print(f"  {'step':<8} {total:9.3f} ms")


# --------------------------------------------------------------------------- simulate


def _args_simulate(p: argparse.ArgumentParser) -> None:
    p.add_argument("scene", help="scene TOML file, or the name of a shipped scene")
    p.add_argument("--steps", type=positive_int("--steps"), default=100)
    p.add_argument("--out", required=True, help="STATE.npz to write")


def _cmd_simulate(args: argparse.Namespace) -> int:
    from fluidbench import gl
    from fluidbench.pipeline import Simulation
    from fluidbench.scene import Scene

    scene = Scene.load(args.scene)
    out = writable(args.out)
    sim = Simulation(scene)
    if args.steps == 0:
        sim.prepare()
    else:
        chunk = max(1, args.steps // 100)
        with progress(args.steps, scene.name) as bar:
            done = 0
            while done < args.steps:
                k = min(chunk, args.steps - done)
                sim.step(k)
                done += k
                bar.update(k)
    state = sim.state()
    np.savez(out, **state)
    _print_timings(sim.timings, gl.renderer(), sim.timer.clock)
    print(f"wrote {out} ({scene.n} particles, {sim.steps} steps, t = {sim.time:.4g} s)")
    return 0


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


COMMANDS: dict[str, tuple[str, Callable[[argparse.ArgumentParser], None],
                          Callable[[argparse.Namespace], int]]] = {
    "simulate": ("run a scene and write its final state", _args_simulate, _cmd_simulate),
    "device": ("the GL device, its limits, and whether it meets the GLES 3.2 minimums",
               _args_device, _cmd_device),
}


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="fluidbench", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name, (help_text, add_arguments, _) in COMMANDS.items():
        add_arguments(sub.add_parser(name, help=help_text, description=help_text))
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    warnings.simplefilter("once")
    warnings.showwarning = _one_line_warning
    try:
        return COMMANDS[args.command][2](args)
    except FluidbenchError as exc:
        sys.stderr.write(f"fluidbench: {exc}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("fluidbench: interrupted; results already written are kept\n")
        return 130


def _one_line_warning(message, category, filename, lineno, file=None, line=None):  # type: ignore
    sys.stderr.write(f"fluidbench: warning: {message}\n")


if __name__ == "__main__":
    raise SystemExit(main())
