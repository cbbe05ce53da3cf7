"""The peers experiment: fairness of the shared work, the subprocess protocol (a missing or
crashing peer is a note, never a failure), the harness rows and the report's rules.

Peer packages are optional (``pip install -e .[peers]``): a test that needs one skips when it is
absent; fluidbench's own side and the fairness checks run everywhere.
"""

import importlib.util
import json
import os
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fluidbench import kernels
from fluidbench.bench import results, validation
from fluidbench.bench.peers import TOOLS, PeerCrashed, PeerFailed, PeerMissing, PeerProcess, start
from fluidbench.bench.peers import experiment as peers_experiment
from fluidbench.bench.peers import families as peers_families
from fluidbench.bench.peers import report as peers_report
from fluidbench.bench.peers.splishsplash import scene_json, wall_gap
from fluidbench.bench.peers.work import (
    grid_keys,
    grid_work,
    mesh_metrics,
    mesh_work,
    same_mesh,
    step_scene,
)
from fluidbench.grid import neighbours_seen

TESTS = Path(__file__).resolve().parent
FIXTURE_ENV = {"PYTHONPATH": os.pathsep.join(filter(None, [str(TESTS),
                                                          os.environ.get("PYTHONPATH")]))}


def installed(module: str) -> bool:
    return importlib.util.find_spec(module) is not None


def fixture(tool: str, timeout: float = 30.0) -> PeerProcess:
    return PeerProcess("peer_fixtures", tool, {}, FIXTURE_ENV, timeout)


# --------------------------------------------------------------------------- the shared work


def test_grid_work_is_deterministic_and_keys_match_fluidbench(rng):
    n = int(rng.integers(100, 5000))
    a, b = grid_work(n, seed=3), grid_work(n, seed=3)
    assert np.array_equal(a.positions, b.positions) and a.h == 1.0 / a.cells
    from fluidbench.grid import GridSpec

    spec = GridSpec((a.cells,) * 3, (a.h,) * 3)
    assert np.array_equal(grid_keys(a.positions, a.cells),
                          spec.keys_of(a.positions.astype(np.float64)))


def test_splishsplash_scene_is_the_same_particles_and_h(rng):
    """Equal work without running SPlisHSPlasH: its sampling rule (round((end - start) / 2r) - 1
    particles per axis at start + 2r (i + 1)) applied to the scene we write gives exactly
    fluidbench's particles, and its support radius 4r is fluidbench's h."""
    scene = step_scene(int(rng.integers(2000, 40000)))
    raw = scene_json(scene, "wcsph", "box.obj")
    r = raw["Configuration"]["particleRadius"]
    assert 4 * r == pytest.approx(scene.sph.smoothing_length)
    points = []
    for block in raw["FluidBlocks"]:
        start, end = np.asarray(block["start"]), np.asarray(block["end"])
        steps = np.round((end - start) / (2 * r)).astype(int) - 1
        axes = [start[a] + 2 * r * (np.arange(steps[a]) + 1) for a in range(3)]
        points.append(np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3))
    theirs = np.concatenate(points)
    assert len(theirs) == scene.n
    key = lambda p: p[np.lexsort(np.floor(p / scene.spacing).T)]  # noqa: E731
    np.testing.assert_allclose(key(theirs), key(scene.positions), atol=1e-9)
    assert raw["Configuration"]["timeStepSize"] == scene.sph.dt
    assert raw["Materials"][0]["density0"] == scene.sph.rest_density
    sph = scene.sph
    nu = raw["Materials"][0]["Standard viscosity"]["viscosity"]
    assert nu == pytest.approx(sph.viscosity / sph.rest_density)
    # the whole validation runs carry the artificial viscosity's alpha c h / 10 as well
    with_art = scene_json(scene, "wcsph", "box.obj", artificial=True)
    assert with_art["Materials"][0]["Standard viscosity"]["viscosity"] == pytest.approx(
        nu + sph.artificial_viscosity * sph.speed_of_sound * sph.smoothing_length / 10)


def _akinci_layer_total(scene, gap: float) -> float:
    """The outermost lattice layer's density over the interior's with a flat wall of Akinci
    boundary particles (sampled at 0.74 spacings, as SPlisHSPlasH samples these walls, each of
    volume 1 / sum_k W over its wall) ``gap`` below it: a discrete sum, averaged over where the
    particle sits against the wall's sampling."""
    h, dx, kernel = scene.sph.smoothing_length, scene.spacing, scene.sph.kernel
    ticks = np.arange(-3, 4) * dx
    x, y, z = np.meshgrid(ticks, ticks, ticks, indexing="ij")
    w = kernels.density_kernel(np.sqrt(x**2 + y**2 + z**2), h, kernel)
    fluid = w[:, :, 3:].sum() / w.sum()  # the layer itself and those above it
    b = 0.74 * dx
    grid = np.arange(-8, 9) * b
    bx, by = np.meshgrid(grid, grid, indexing="ij")
    volume = 1.0 / kernels.density_kernel(np.hypot(bx, by), h, kernel).sum()
    shares = [volume * kernels.density_kernel(
        np.sqrt((bx - ox) ** 2 + (by - oy) ** 2 + gap**2), h, kernel).sum()
        for ox in np.linspace(0, b, 5, endpoint=False)
        for oy in np.linspace(0, b, 5, endpoint=False)]
    return float(fluid + np.mean(shares))


@pytest.mark.parametrize("kernel", ["mueller", "wendland"])
def test_splishsplash_walls_complete_the_outermost_layer(kernel):
    """The whole validation runs put SPlisHSPlasH's boundary particles where a flat wall of
    them brings the outermost layer to rest density.  The wall's part is checked
    independently (the product integrates the kernel over a plane; here a discrete wall of
    Akinci particles sums it); the layer's own share is the same lattice sum in both.  At
    SPlisHSPlasH's own one spacing, with the scene's mass, that layer starts compressed."""
    scene = step_scene(4000, {"sph.kernel": kernel, "sph.wall_model": "mirror"})
    gap = wall_gap(scene)
    assert scene.spacing < gap < 1.25 * scene.spacing
    assert _akinci_layer_total(scene, gap) == pytest.approx(1.0, abs=0.01)
    assert _akinci_layer_total(scene, scene.spacing) > 1.03
    raw = scene_json(scene, "wcsph", "box.obj", gap=gap)["RigidBodies"][0]
    lo, hi = scene.domain.lo, scene.domain.lo + scene.domain.extent
    wall_lo = np.asarray(raw["translation"])
    wall_hi = wall_lo + np.asarray(raw["scale"])
    positions = scene.positions.astype(np.float64)
    # the outermost particles against the floor and the x = 0 wall: gap from the walls
    assert positions[:, 1].min() - wall_lo[1] == pytest.approx(gap, rel=1e-6)
    assert positions[:, 0].min() - wall_lo[0] == pytest.approx(gap, rel=1e-6)
    np.testing.assert_allclose(wall_hi - hi, lo - wall_lo, rtol=1e-9)
    # the default is SPlisHSPlasH's own: one spacing
    own = scene_json(scene, "wcsph", "box.obj")["RigidBodies"][0]
    assert positions[:, 1].min() - own["translation"][1] == pytest.approx(scene.spacing)


def test_neighbours_seen_counts_the_true_neighbours(rng):
    scene = step_scene(3000, {"grid.query": "cell27"})
    local = scene.positions - scene.domain.lo + rng.normal(0, 1e-3, scene.positions.shape)
    local = np.clip(local, 0, scene.domain.extent)
    h = scene.sph.smoothing_length
    d2 = ((local[:, None] - local[None]) ** 2).sum(-1)
    brute = (np.count_nonzero(d2 < h * h) - len(local)) / len(local)
    assert neighbours_seen(scene, local, complete=True, sample=len(local)) == pytest.approx(brute)
    corner8 = step_scene(3000)
    assert neighbours_seen(corner8, local, complete=False, sample=len(local)) < brute


def test_mesh_metrics_match_fluidbench_reference_mesh():
    from fluidbench.stages.field import SampleGrid, from_volume
    from fluidbench.stages.mesh import marching_cubes_reference

    work = mesh_work(20)
    grid = SampleGrid.from_bounds((0, 0, 0), (1, 1, 1), work.samples)
    mesh = marching_cubes_reference(from_volume(work.field, (work.spacing,) * 3), grid, work.iso)
    metrics = mesh_metrics(mesh.vertices, mesh.faces)
    assert metrics["triangles"] == mesh.n_triangles > 100
    assert metrics["area"] == pytest.approx(mesh.area(), rel=1e-9)
    soup = mesh.vertices[mesh.faces].reshape(-1, 3)  # the same triangles as a soup
    assert mesh_metrics(soup) == pytest.approx(metrics)
    assert same_mesh(metrics, metrics)
    assert not same_mesh(metrics, {"triangles": metrics["triangles"] * 1.1,
                                   "area": metrics["area"]})
    assert not same_mesh(metrics, {"triangles": metrics["triangles"],
                                   "area": metrics["area"] * 1.02})


MESHERS = ["fluidbench-classic", "fluidbench-geometry", "skimage-lewiner", "skimage-lorensen",
           "vtk-flyingedges", "pymcubes"]


def test_every_mesher_extracts_the_same_mesh_of_a_small_field(ctx):
    """Fairness before timing: each tool, in its own subprocess, meshes the same field into
    the same triangle count and area as fluidbench's float64 reference."""
    from fluidbench.stages.field import SampleGrid, from_volume
    from fluidbench.stages.mesh import marching_cubes_reference

    work = mesh_work(24)
    grid = SampleGrid.from_bounds((0, 0, 0), (1, 1, 1), work.samples)
    ref = marching_cubes_reference(from_volume(work.field, (work.spacing,) * 3), grid, work.iso)
    reference = mesh_metrics(ref.vertices, ref.faces)
    measured = []
    for name in MESHERS:
        if TOOLS[name].missing():
            continue
        try:
            peer = start(name, {"S": work.samples}, timeout=120)
        except PeerMissing:
            continue  # e.g. a fluidbench form not in this checkout
        try:
            peer.setup()
            assert peer.run()["mesh"] > 0
            info = peer.info()
        finally:
            peer.close()
        assert same_mesh(info, reference), (name, info, reference)
        assert info["triangles"] == reference["triangles"], name
        measured.append(name)
    assert "fluidbench-classic" in measured


# --------------------------------------------------------------------------- the subprocess


def test_protocol_runs_commands_in_one_persistent_child():
    peer = fixture("steady")
    try:
        peer.setup()
        assert peer.run() == {"grid": 1.0}
        assert peer.run() == {"grid": 1.0}
        assert peer.info()["calls"] == 2
    finally:
        peer.close()
    peer.close()  # closing twice is harmless


def test_a_crashing_peer_is_reported_not_fatal():
    peer = fixture("crash")
    assert peer.run() == {"grid": 1.0}
    with pytest.raises(PeerCrashed, match="signal 11"):
        peer.run()
    with pytest.raises(PeerFailed, match="closed"):
        peer.run()


def test_a_hanging_peer_is_stopped_after_its_timeout():
    peer = fixture("hang", timeout=1.0)
    with pytest.raises(PeerCrashed, match="no answer within 1 s"):
        peer.run()


def test_a_peer_error_and_a_missing_package_become_notes():
    peer = fixture("raises")
    with pytest.raises(PeerFailed, match="ValueError: bad input"):
        peer.run()
    with pytest.raises(PeerMissing, match="not installed"):
        fixture("missing")


def test_a_tool_whose_package_is_absent_never_starts(monkeypatch):
    tool = TOOLS["taichi-cpu"]
    monkeypatch.setitem(TOOLS, "taichi-cpu", type(tool)(**{**tool.__dict__,
                                                          "requires": ("no_such_pkg",)}))
    with pytest.raises(PeerMissing, match="no_such_pkg is not installed"):
        start("taichi-cpu", {"N": 1000})


def test_workload_turns_a_crash_into_nan_rows_with_a_note(monkeypatch):
    monkeypatch.setattr(peers_families, "start", lambda *a, **k: fixture("crash"))
    workload = peers_families.PeerWorkload("numpy-argsort", {"N": 1})
    workload.setup()
    assert workload.run() == {"grid": 1.0}
    assert np.isnan(workload.run()["grid"])  # the crash
    assert np.isnan(workload.run()["grid"])  # and nothing after it
    info = workload.info()
    assert "signal 11" in info["note"] and set(info) <= set(results.COLUMNS)
    workload.close()


# --------------------------------------------------------------------------- harness and report


def test_peers_experiment_writes_schema_rows_and_notes(tmp_path, monkeypatch, ctx):
    tool = TOOLS["scipy-ckdtree"]
    monkeypatch.setitem(TOOLS, "scipy-ckdtree", type(tool)(**{**tool.__dict__,
                                                            "requires": ("no_such_pkg",)}))
    variants = ["fluidbench-counting", "numpy-argsort", "scipy-ckdtree", "fluidbench-geometry"]
    if installed("mcubes"):
        variants.append("pymcubes")
    runs = peers_experiment.run("quick", tmp_path, variants=variants, device="test",
                                progress=False)
    assert [r.path.name for r in runs] == ["peers_grid.csv", "peers_mesh.csv"]
    frame = results.read([r.path for r in runs])
    assert tuple(frame.columns) == results.COLUMNS
    assert set(frame["variant"]) == set(variants)
    skipped = frame[frame["variant"] == "scipy-ckdtree"]
    assert skipped["ms"].isna().all() and skipped["note"].str.contains("not installed").all()
    ran = frame[frame["variant"] != "scipy-ckdtree"]
    assert (ran["ms"] > 0).all() and ran["renderer"].notna().all()
    grid = ran[ran["stage"] == "grid"]
    assert set(grid["N"]) == {4096} and set(grid["C"]) == {grid_work(4096).cells}
    mesh = frame[(frame["stage"] == "mesh")]
    assert mesh["triangles"].nunique() == 1  # the same mesh from every tool

    section = peers_report.section(frame, tmp_path)
    assert (tmp_path / "figures" / "peers.png").stat().st_size > 5000
    table = (tmp_path / "tables" / "peers.md").read_text()
    assert "numpy-argsort" in table and "vs best" in table
    assert "## Against the tools you know" in section and "### test" in section
    assert "not run: scipy-ckdtree" in section and "numpy-argsort" in section


def _rows(device, work, size, variant, ms, **extra):
    key = {"grid": "N", "step": "N", "mesh": "S"}[work]
    return [{"experiment": f"peers_{work}", "variant": variant, "device": device, key: size,
             "stage": "mesh" if work == "mesh" else work, "repeat": r, "ms": ms * (1 + r / 100),
             "point": f"variant={variant} {key}={size}", "renderer": "x", **extra}
            for r in range(3)]


def test_standing_rules_decide_the_text():
    rows = []
    rows += _rows("gpu", "step", 1000, "fluidbench-report", 20.0)
    rows += _rows("gpu", "step", 1000, "fluidbench-best", 10.0)
    rows += _rows("gpu", "step", 1000, "taichi-cpu", 30.0)  # x3: ahead
    rows += _rows("gpu", "step", 1000, "splishsplash-wcsph", 10.5)  # x1.05: level
    rows += _rows("gpu", "step", 1000, "splishsplash-dfsph", 2.0)  # x0.2: behind
    rows += _rows("gpu", "mesh", 64, "fluidbench-classic", 5.0, triangles=100, area=1.0)
    rows += _rows("gpu", "mesh", 64, "pymcubes", 50.0, triangles=100, area=1.0)
    rows += _rows("gpu", "mesh", 64, "vtk-flyingedges", 1.0, triangles=90, area=0.9)
    frame = pd.DataFrame(rows).reindex(columns=list(results.COLUMNS))
    table = peers_report.points(frame)
    ratio = peers_report.ratios(table).set_index("peer")
    assert ratio.loc["taichi-cpu", "vs_best"] == pytest.approx(3.0)
    assert ratio.loc["taichi-cpu", "vs_report"] == pytest.approx(1.5)
    assert "vtk-flyingedges" not in ratio.index  # its mesh differs: never compared
    text = "\n".join(peers_report.summary_lines(table))
    assert "against taichi-cpu: fluidbench is ahead" in text
    assert "against splishsplash-wcsph: fluidbench is level" in text
    assert "against splishsplash-dfsph: fluidbench is behind" in text
    assert "against pymcubes: fluidbench is ahead" in text and "x10" in text
    assert [peers_report.standing(r) for r in (1.1, 1.0, 1 / 1.1)] == ["ahead", "level",
                                                                      "behind"]


def test_a_run_of_fluidbench_alone_has_a_section_without_ratios(tmp_path):
    """A GPU machine without the peers (make gpu-targets) measures fluidbench's variants
    alone: the section lists them and compares nothing."""
    rows = _rows("gpu", "step", 1000, "fluidbench-report", 20.0)
    rows += _rows("gpu", "step", 1000, "fluidbench-best", 2.0)
    frame = pd.DataFrame(rows).reindex(columns=list(results.COLUMNS))
    assert peers_report.ratios(peers_report.points(frame)).empty
    section = peers_report.section(frame, tmp_path)
    assert "### gpu" in section and "against" not in section
    assert "fluidbench-best" in (tmp_path / "tables" / "peers.md").read_text()


def test_definition_covers_every_work_and_profile():
    definitions = peers_experiment.load()
    assert set(definitions) == {"grid", "step", "mesh"}
    for work, exp in definitions.items():
        assert set(exp.profiles) == {"quick", "default", "full"}
        assert all(TOOLS[v].work == work for v in exp.variants)
        assert any(TOOLS[v].ours for v in exp.variants)
        assert any(not TOOLS[v].ours for v in exp.variants)


def test_cli_run_peers_bad_input_exits_2(capsys, tmp_path):
    from fluidbench.cli import main

    for argv, message in ((["--variants", "nope"], "not a peers tool"),
                          (["--set", "Q=1"], "not a parameter of experiment peers")):
        assert main(["run", "peers", *argv, "--out", str(tmp_path)]) == 2
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err


# --------------------------------------------------------------------------- peers' physics


@pytest.mark.skipif(not installed("taichi"),
                    reason="taichi not installed (pip install -e .[peers])")
def test_taichi_step_is_fluidbench_reference_physics(tmp_path):
    """The Taichi step written for the comparison computes what fluidbench computes: one step
    against the float64 reference of ``force.step_reference`` (run in a subprocess, so Taichi's
    runtime never enters this one)."""
    import subprocess
    import sys

    script = (
        "import json, numpy as np\n"
        "from fluidbench.bench.peers.taichi_sph import TaichiStep\n"
        "from fluidbench.stages.force import step_reference\n"
        "peer = TaichiStep({'N': 1500, 'threads': 1}, 'cpu')\n"
        "scene = peer.scene\n"
        "x0 = peer.k['x'].to_numpy().astype(np.float64)\n"
        "v0 = peer.k['v'].to_numpy().astype(np.float64)\n"
        "peer.run()\n"
        "ref = step_reference(scene, x0, v0)\n"
        "dv = np.abs(peer.k['v'].to_numpy() - ref['velocity']).max()\n"
        "scale = np.abs(ref['velocity'] - v0).max()\n"
        "print(json.dumps({'dv': float(dv), 'scale': float(scale), 'n': scene.n}))\n")
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=240, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["scale"] > 0
    assert result["dv"] <= 1e-3 * result["scale"] + 1e-5, result


@pytest.mark.skipif(not installed("pysplishsplash"),
                    reason="pysplishsplash not installed (pip install -e .[peers])")
def test_splishsplash_runs_headless_on_fluidbench_particles():
    peer = start("splishsplash-wcsph", {"N": 2000}, threads=1, timeout=120)
    try:
        peer.setup()
        assert peer.run()["step"] > 0
        info = peer.info()
    finally:
        peer.close()
    scene = step_scene(2000)
    assert info["N"] == scene.n
    assert info["h"] == pytest.approx(scene.sph.smoothing_length, rel=1e-6)
    assert float(info["lattice_error"]) < 1e-6  # the very particles fluidbench starts from
    assert info["neighbours"] > 10


@pytest.mark.skipif(not installed("pysplishsplash"),
                    reason="pysplishsplash not installed (pip install -e .[peers])")
def test_splishsplash_dam_break_starts_from_the_scene_and_stays_within_physics():
    """SPlisHSPlasH's validation dam-break starts from fluidbench's particles (lattice_error)
    and mass with the scene's Wendland kernels, and its front stays within the shallow-water
    bound and near the data (from its own lattice and walls one spacing away its start blew
    up: at 8000 particles the front ran at x1.3 the bound and +170 % ahead at T = 1.2)."""
    workload = validation.splishsplash("front")({"N": 512, "query": "cell27"})
    try:
        workload.setup()
        workload.run()
        info = workload.info()
    finally:
        workload.close()
    config = dict(part.split("=", 1) for part in info["config"].split())
    assert config["kernel"] == "1/1"
    assert float(config["lattice_error"]) < 1e-6
    scene = validation.SurgeFrontWorkload({"N": 512, "query": "cell27"}).scene
    density_norm, _ = kernels.normalization(scene.sph, scene.spacing)
    assert float(config["mass"].removesuffix("kg")) == pytest.approx(
        scene.particle_mass * density_norm, rel=1e-5)
    assert 0.3 < info["bound_ratio"] < 1.0
    assert info["front_error"] < 0.15
