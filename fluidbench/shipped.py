"""Where the shipped experiment definitions and scenes live: package data, so an installed
wheel finds them as a checkout does.

They are ``fluidbench/experiments/`` (``*.toml``, ``peers/``, ``scenes/``); the repository's
top-level ``experiments/`` is a link to that folder, the one users read and edit.  pip installs
a wheel unpacked, so the package's resources are files on disk: the folders are plain paths.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

EXPERIMENT_DIR = Path(str(resources.files("fluidbench").joinpath("experiments")))
SCENE_DIR = EXPERIMENT_DIR / "scenes"
