"""Every shader compiles from its declared interface, on both backends, in the GL context and,
where glslangValidator is installed, for the OpenGL ES profiles the loader names: 3.10 (3.20
with a geometry stage) natively, 3.00 for the vertex passes a browser runs (WebGL2)."""

import re
import shutil
import subprocess
import warnings

import numpy as np
import pytest

from fluidbench import gl, glsl, kernels
from fluidbench.pipeline import Simulation
from fluidbench.scene import QueryCoverageWarning, Scene
from fluidbench.stages.render import Frame

PROGRAMS = sorted(p.stem for p in glsl.SHADER_DIR.glob("*.glsl") if not p.stem.endswith("_inc"))
EXT = {"vertex": "vert", "geometry": "geom", "fragment": "frag", "compute": "comp"}
#: the programs WebGL2 cannot have: a geometry stage, or compute alone
NOT_WEBGL2 = {name for name in PROGRAMS
              if "geometry" in glsl.load(name).stages or glsl.load(name).stages == ["compute"]}


def defines_for(name):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", QueryCoverageWarning)
        scene = Scene.load("drop")
    defines = kernels.shader_defines(scene)
    # programs may need defines of their own beyond the physics; they declare them in a
    # "// defines: NAME=VALUE ..." comment (for example the fused bitonic step's LEVELS)
    from fluidbench.stages.field import REUSE_PLAN
    from fluidbench.stages.mesh import COMPACT_PLAN
    from fluidbench.stages.sort import incremental_plan

    plan = {"field": REUSE_PLAN, "field_reuse": REUSE_PLAN, "mc_compact": COMPACT_PLAN,
            "incremental_sort": incremental_plan(4)}.get(name)
    defines.update(plan.defines() if plan else {})
    text = (glsl.SHADER_DIR / f"{name}.glsl").read_text()
    for match in re.finditer(r"//\s*defines:\s*(.*)", text):
        for pair in match.group(1).split():
            key, value = pair.split("=")
            defines[key] = value
    return defines


def layouts(name, backend="vertex"):
    """The field layouts a program is built for: (phi, grad phi), and phi alone where it
    reads or writes that (PHI_ONLY, [surface] normals = "differences"); and the scene's
    gpu settings where it reads them: mediump surface passes, half storage (vertex only); and
    the mirror walls where it has them."""
    text = "\n".join(line for _, _, line in glsl.load(name).lines)
    out = [{}, {"PHI_ONLY": 1}] if "PHI_ONLY" in text else [{}]
    if "SURFACE_PRECISION" in text:
        out.append({"SURFACE_PRECISION": "mediump"})
    if "STORAGE_F16" in text and backend == "vertex":
        out.append({"STORAGE_F16": 1})
    if "WALL_MIRROR" in text:  # the mirror walls' branches, with no slip in one viscosity
        out.append({"WALL_MIRROR": 1, "WALL_NO_SLIP": 1, "WALL_ARTIFICIAL_SLIP": 1})
    return out


def backends(name):
    stages = glsl.load(name).stages
    return [b for b, has in (("vertex", any(s != "compute" for s in stages)),
                             ("compute", "compute" in stages)) if has]


def test_every_program_file_leaves_the_version_to_the_loader():
    assert PROGRAMS
    for name in PROGRAMS:
        source = glsl.source(name, glsl.load(name).stages[0])
        assert re.match(r"#version (300|310|320) es\n", source), name
        assert "#version" not in "\n".join(t for _, _, t in glsl.load(name).lines)


@pytest.mark.parametrize("name", PROGRAMS)
def test_program_compiles_from_its_declaration_on_every_backend(ctx, name):
    for backend in backends(name):
        for layout in layouts(name, backend):
            defines = {**defines_for(name), **layout}
            if backend == "compute":
                defines.setdefault("LOCAL_SIZE", gl.LOCAL_SIZE)
            program = gl.Program(name, defines, backend)
            # every declared output of the vertex backend is a captured varying, in order
            if backend == "vertex":
                outputs = program.file.interface.outputs("vertex")
                assert program.varyings == [d.varying for d in outputs]


def validate(tmp_path, name, stage, defines, target):
    source = glsl.source(name, stage, defines, target)
    path = tmp_path / f"{name}.{EXT[stage]}"
    path.write_text(source)
    result = subprocess.run(["glslangValidator", str(path)], capture_output=True, text=True)
    assert result.returncode == 0, f"{name} ({target}):\n" + result.stdout + result.stderr


@pytest.mark.skipif(shutil.which("glslangValidator") is None, reason="glslangValidator missing")
@pytest.mark.parametrize("name", PROGRAMS)
def test_program_validates_for_es(tmp_path, name):
    for stage in glsl.load(name).stages:
        for layout in layouts(name, "compute" if stage == "compute" else "vertex"):
            defines = {**defines_for(name), **layout}
            validate(tmp_path, name, stage, defines, "native")
            if stage != "compute" and name not in NOT_WEBGL2:
                validate(tmp_path, name, stage, defines, "webgl2")


#: Parts of a program its defines comment does not name: the incremental sort's gathers
#: and the field's vertex-pass reuse (in both field layouts).
PARTS = [("incremental_gather", {"MOVED": 1}), ("incremental_gather", {"KEPT": 1}),
         ("field", {"REUSE": 1, "SAMPLE_LIST": 0, "FLUID_BOUNDS": 0}),
         ("field", {"REUSE": 1, "SAMPLE_LIST": 0, "FLUID_BOUNDS": 0, "PHI_ONLY": 1})]


@pytest.mark.skipif(shutil.which("glslangValidator") is None, reason="glslangValidator missing")
@pytest.mark.parametrize(("name", "part"), PARTS)
def test_program_parts_validate_for_es(tmp_path, name, part):
    named = {"incremental_gather": "MOVED"}.get(name)
    defines = {k: v for k, v in defines_for(name).items() if k != named} | part
    for stage in (s for s in glsl.load(name).stages if s != "compute"):
        for target in ("native", "webgl2"):
            validate(tmp_path, name, stage, defines, target)


def test_declarations_become_each_backends_bindings():
    density = glsl.source("density", "compute", {"NEAR_CAP": 64})
    assert ("layout(rgba32f, binding = 0) readonly uniform highp image2D u_position;"
            in density)
    assert ("layout(std430, binding = 0) readonly buffer u_cell_start_block "
            "{ int u_cell_start[]; };") in density
    assert "writeonly buffer density_block { vec2 density[]; };" in density
    vertex = glsl.source("density", "vertex", {})
    assert "uniform highp sampler2D u_position;" in vertex
    assert "uniform highp isampler2D u_cell_start;" in vertex
    assert "out vec2 v_density;" in vertex and "store_neighbours" not in vertex
    keys = glsl.source("cell_keys", "vertex", {})
    assert "flat out uvec2 v_pair;" in keys


def test_compiler_errors_name_the_file_and_line(tmp_path, monkeypatch, ctx):
    (tmp_path / "broken_inc.glsl").write_text(
        "// fine\n// fine\nfloat broken() { return 1.0 + ; }\n")
    (tmp_path / "broken.glsl").write_text(
        "// a program whose include does not compile\n#if defined VERTEX_SHADER\n"
        "precision highp float;\n#include \"broken_inc.glsl\"\n#pragma output vec4 value\n"
        "void main() { store_value(0, vec4(broken())); }\n#endif\n")
    monkeypatch.setattr(glsl, "SHADER_DIR", tmp_path)
    glsl.load.cache_clear()
    try:
        with pytest.raises(glsl.ShaderError, match=r"broken_inc\.glsl:3\b"):
            gl.Pass("broken")
    finally:
        glsl.load.cache_clear()


def test_a_plan_reordered_changes_nothing(ctx, monkeypatch, rng):
    """The plans' fields are named: reversing their order moves every offset, and the
    shaders (given the offsets as defines) and Python (reading fields by name) follow."""
    from fluidbench.gl import Struct
    from fluidbench.stages import field, mesh, sort
    from fluidbench.stages.sort import gpu_sort

    def reversed_(struct):
        return Struct(struct.prefix, *reversed(struct.fields))

    x = np.linspace(-1, 1, 20)
    g = np.meshgrid(x, x, x, indexing="ij")
    values = 0.8 - np.sqrt(sum(a * a for a in g))
    grid = field.SampleGrid.from_bounds((0, 0, 0), (1, 1, 1), 20)
    volume = field.from_volume(values, grid.spacing)
    keys = rng.integers(0, 300, 5000)

    def results():
        drawn = mesh.CompactMarchingCubes()
        frame = Frame((64, 48))
        array = mesh.upload_field(volume, grid)
        try:
            mesh.draw_surface(drawn, array, grid, 0.0, frame)
            image = frame.image()
        finally:
            for thing in (drawn, frame, array):
                thing.release()
        with Simulation(Scene.load("drop").with_values(
                {"surface.reuse": 0.001, "surface.samples": 24})) as sim:
            sim.step(3)
            sim.prepare()
            phi = sim.field()
        return (mesh.gpu_marching_cubes(volume, grid, 0.0, mesh.CompactMarchingCubes),
                gpu_sort(keys, sort.IncrementalSort), image, phi)

    before = results()
    monkeypatch.setattr(mesh, "COMPACT_PLAN", reversed_(mesh.COMPACT_PLAN))
    monkeypatch.setattr(field, "REUSE_PLAN", reversed_(field.REUSE_PLAN))
    original = sort.incremental_plan
    monkeypatch.setattr(sort, "incremental_plan", lambda passes: reversed_(original(passes)))
    assert mesh.COMPACT_PLAN.offsets["draw"] != 0 and field.REUSE_PLAN.offsets["samples"] != 3
    after = results()
    np.testing.assert_array_equal(before[0].triangle_set(), after[0].triangle_set())
    np.testing.assert_array_equal(before[0].vertices, after[0].vertices)
    for a, b in zip(before[1], after[1], strict=True):
        np.testing.assert_array_equal(a, b)
    assert before[2].std() > 1.0  # the surface is in the picture
    np.testing.assert_array_equal(before[2], after[2])
    assert before[3].max() > 0.5
    np.testing.assert_array_equal(before[3], after[3])
