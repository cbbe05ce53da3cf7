"""The README's examples run: every shell command and Python block, at small sizes, so the
README and the behaviour cannot drift apart.

Sizes are substituted mechanically (:data:`SMALLER`): steps, frames, sizes, profiles and N
shrink; every command runs in one fresh folder, in the README's order (a later command reads
what an earlier one wrote).  A command is skipped only by a rule of :data:`SKIP`, each with
its reason, and every rule must still match a command (a rule left behind fails).  The
```yaml block is a CI workflow (its commands need GitHub's matrix and artifacts), not a
command a reader types; the ```toml block is checked as a scene.
"""

import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()

#: (pattern a command matches, why it is not run here)
SKIP = [
    (r"^make (test|reproduce-figures)\b",
     "the test suite itself, and every experiment at the default profile (minutes)"),
    (r"^fluidbench serve\b",
     "a server that waits for a browser, a phone's (tests/test_web_*.py drive it)"),
    (r"^fluidbench reproduce\b",
     "every experiment: minutes even at the quick profile (tests/test_bench.py runs it)"),
]

#: (pattern, replacement): what makes a README command small
SMALLER = [
    (r"--steps \d+", "--steps 4"),
    (r"--every \d+", "--every 2"),
    (r"--mesh-every \d+", "--mesh-every 2"),
    (r"--size \d+x\d+", "--size 64x48"),
    (r"--profile (default|full)", "--profile quick"),
    (r"\bN=[\d,]+", "N=1024"),
    (r"--particles \d+", "--particles 2000"),
    (r"--samples \d+", "--samples 16"),
    (r"\$\{SLURM_ARRAY_TASK_ID\}", "0"),
]


def blocks(language):
    return [(README[:m.start()].count("\n") + 1, m.group(1))
            for m in re.finditer(rf"```{language}\n(.*?)```", README, re.S)]


def commands():
    """Every command of the shell blocks: continuations joined, comments dropped."""
    out = []
    for line_number, text in blocks("sh"):
        text = text.replace("\\\n", " ")
        for offset, line in enumerate(text.splitlines()):
            line = line.strip()
            if not line or line.startswith("#"):
                continue
            out.append((line_number + 1 + offset, re.sub(r"\s+#.*$", "", line)))
    return out


def skip_reason(command):
    return next((why for pattern, why in SKIP if re.search(pattern, command)), None)


def smaller(command):
    for pattern, replacement in SMALLER:
        command = re.sub(pattern, replacement, command)
    return command


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    path = tmp_path_factory.mktemp("readme")
    # a second machine's results, as `plot ... other-machine/data/*.csv` merges them
    (path / "other-machine" / "data").mkdir(parents=True)
    return path


def env():
    bin_dir = str(Path(sys.executable).parent)
    return {**os.environ, "PATH": bin_dir + os.pathsep + os.environ.get("PATH", "")}


def test_every_skip_rule_still_matches_a_command():
    for pattern, _ in SKIP:
        assert any(re.search(pattern, c) for _, c in commands()), f"unused rule: {pattern}"


@pytest.mark.parametrize("line, command", [(n, c) for n, c in commands() if skip_reason(c)])
def test_skipped_command(line, command):
    """Listed in the summary (pytest -ra) with its rule's reason."""
    pytest.skip(f"README.md:{line} `{command}`: {skip_reason(command)}")


def test_the_readme_has_examples():
    assert len(commands()) >= 15 and blocks("python")


def test_every_shell_command_runs(folder):
    ran = []
    for line, command in commands():
        if skip_reason(command):
            continue
        small = smaller(command)
        if small.startswith("fluidbench plot") and "other-machine" in small:
            for csv in (folder / "reports" / "data").glob("*.csv"):
                (folder / "other-machine" / "data" / csv.name).write_bytes(csv.read_bytes())
        done = subprocess.run(["bash", "-c", small], cwd=folder, env=env(), capture_output=True,
                              text=True, timeout=300)
        assert done.returncode == 0, f"README.md:{line}: {small}\n{done.stderr}"
        ran.append(small)
    assert len(ran) >= 12


def test_every_python_block_runs(folder):
    for line, code in blocks("python"):
        small = re.sub(r"\.step\(\d+\)", ".step(4)", code)
        done = subprocess.run([sys.executable, "-c", small], cwd=folder, env=env(),
                              capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, f"README.md:{line}:\n{done.stderr}"


def test_the_scene_format_block_is_a_valid_scene():
    from fluidbench.scene import Scene

    (line, text), = blocks("toml")
    scene = Scene.from_dict(tomllib.loads(text), source=f"README.md:{line}")
    assert scene.surface is not None and scene.n > 1


def test_the_video_hint_is_the_one_the_error_gives():
    from fluidbench.stages.render import VIDEO_HINT

    assert VIDEO_HINT in " ".join(README.split())
