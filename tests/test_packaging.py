"""The package as a user installs it: a wheel built from the source, installed into a fresh
virtual environment, run from a folder that is not the checkout.  Its shipped scenes and
experiments are package data; nothing is looked up next to the checkout."""

import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """The wheel installed into a new venv (no network: built without isolation, installed
    without dependencies, which the venv reads from this environment's site-packages)."""
    base = tmp_path_factory.mktemp("wheel")
    source = base / "source"  # a copy, so the build leaves nothing in the checkout
    source.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, source / name)
    shutil.copytree(ROOT / "fluidbench", source / "fluidbench",
                    ignore=shutil.ignore_patterns("__pycache__"))
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "--no-input"]
    subprocess.run([*pip, "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-q",
                    "-w", str(base / "dist"), str(source)], check=True, capture_output=True)
    wheels = list((base / "dist").glob("fluidbench-*.whl"))
    assert len(wheels) == 1
    venv = base / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    python = venv / "bin" / "python"
    site = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_path("
                           "'purelib'))"], check=True, capture_output=True, text=True)
    # the dependencies (numpy, moderngl, ...) from this environment, after the venv's own
    # packages; a path line in a .pth does not run that folder's own .pth files (this
    # environment's editable fluidbench stays out)
    Path(site.stdout.strip(), "dependencies.pth").write_text(
        sysconfig.get_path("purelib") + "\n")
    subprocess.run([*pip, "--python", str(python), "install", "--no-deps", "--no-index", "-q",
                    str(wheels[0])], check=True, capture_output=True)
    elsewhere = base / "elsewhere"
    elsewhere.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    return venv, elsewhere, env


def fluidbench(installed, *args):
    venv, elsewhere, env = installed
    return subprocess.run([str(venv / "bin" / "fluidbench"), *args], cwd=elsewhere, env=env,
                          capture_output=True, text=True, timeout=300)


def test_the_wheel_holds_its_scenes_and_experiments(installed):
    venv, elsewhere, env = installed
    where = subprocess.run([str(venv / "bin" / "python"), "-c", "import fluidbench.shipped as s;"
                            " print(s.SCENE_DIR)"], cwd=elsewhere, env=env, check=True,
                           capture_output=True, text=True).stdout.strip()
    assert Path(where).is_relative_to(venv) and Path(where, "dam-break.toml").is_file()
    listed = fluidbench(installed, "list")
    assert listed.returncode == 0, listed.stderr
    for name in ("sorting", "validation", "peers", "dam-break", "martin-moyce"):
        assert name in listed.stdout
    version = fluidbench(installed, "--version")
    assert version.returncode == 0 and version.stdout.startswith("fluidbench 0.")
    # installed, it is no checkout: its commit is unknown, not that of a repository around it
    assert "(commit unknown)" in version.stdout


def test_the_installed_command_simulates_and_runs(installed):
    venv, elsewhere, env = installed
    done = fluidbench(installed, "simulate", "dam-break", "--steps", "2", "--out", "state.npz")
    assert done.returncode == 0, done.stderr
    assert (elsewhere / "state.npz").is_file()
    done = fluidbench(installed, "run", "sorting", "--quick", "--set", "N=1024", "--out", "res")
    assert done.returncode == 0, done.stderr
    assert (elsewhere / "res" / "data" / "sorting.csv").is_file()


def test_no_command_prints_the_usage(installed):
    done = fluidbench(installed)
    assert done.returncode == 2
    assert done.stderr.startswith("usage: fluidbench") and "simulate" in done.stderr
