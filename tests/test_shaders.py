"""Every shader compiles in the GL context and, where glslangValidator is installed, validates
against the OpenGL ES profile its #version line names."""

import re
import shutil
import subprocess
import warnings

import pytest

from fluidbench import gl, kernels
from fluidbench.scene import QueryCoverageWarning, Scene

PROGRAMS = sorted(p.stem for p in gl.SHADER_DIR.glob("*.glsl") if not p.stem.endswith("_inc"))
EXT = {"vertex": "vert", "geometry": "geom", "fragment": "frag", "compute": "comp"}


def defines_for(name):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", QueryCoverageWarning)
        scene = Scene.load("drop")
    defines = kernels.shader_defines(scene)
    # programs may need defines of their own beyond the physics; they declare them in a
    # "// defines: NAME=VALUE ..." comment (for example the fused bitonic step's LEVELS)
    text = (gl.SHADER_DIR / f"{name}.glsl").read_text()
    for match in re.finditer(r"//\s*defines:\s*(.*)", text):
        for pair in match.group(1).split():
            key, value = pair.split("=")
            defines[key] = value
    return defines


def test_every_program_file_is_glsl_es():
    assert PROGRAMS
    for name in PROGRAMS:
        head = (gl.SHADER_DIR / f"{name}.glsl").read_text().splitlines()[0]
        assert re.fullmatch(r"#version (310|320) es", head), f"{name}.glsl: {head}"


def layouts(name):
    """The field layouts a program is built for: (phi, grad phi), and phi alone where it
    reads or writes that (PHI_ONLY, [surface] normals = "differences")."""
    text = gl.shader_source(name, gl.shader_stages(name)[0], {})
    return [{}, {"PHI_ONLY": 1}] if "PHI_ONLY" in text else [{}]


@pytest.mark.parametrize("name", PROGRAMS)
def test_program_compiles_in_context(ctx, name):
    for layout in layouts(name):
        gl.program(name, {**defines_for(name), **layout})


@pytest.mark.skipif(shutil.which("glslangValidator") is None, reason="glslangValidator missing")
@pytest.mark.parametrize("name", PROGRAMS)
def test_program_validates_for_es(tmp_path, name):
    for stage, layout in ((s, lay) for s in gl.shader_stages(name) for lay in layouts(name)):
        source = gl.shader_source(name, stage, {**defines_for(name), **layout})
        path = tmp_path / f"{name}.{EXT[stage]}"
        path.write_text(source)
        result = subprocess.run(["glslangValidator", str(path)], capture_output=True, text=True)
        assert result.returncode == 0, result.stdout + result.stderr
