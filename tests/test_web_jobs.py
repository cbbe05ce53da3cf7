"""The browser's jobs from the native pipeline (fluidbench/web/jobs.py) and the recorder behind
them (fluidbench/gl.py): every browser experiment's points are jobs, the variants WebGL2 cannot
run say so, and what the page computes from a record is what the native run computed, in this
machine's headless Chromium (SwiftShader) against EGL (llvmpipe)."""

from __future__ import annotations

import base64
import warnings

import numpy as np
import pytest
import web_fakes
from conftest import open_page

from fluidbench import gl
from fluidbench.bench import experiment as experiments
from fluidbench.bench import harness, results
from fluidbench.scene import QueryCoverageWarning, Scene
from fluidbench.stages.field import SampleGrid
from fluidbench.stages.mc_tables import triangle_counts
from fluidbench.stages.mesh import ClassicMarchingCubes, upload_field
from fluidbench.stages.render import Frame, View
from fluidbench.web import headless, jobs
from fluidbench.web.server import Server, check_jobs

WHY = headless.unavailable()
needs_browser = pytest.mark.skipif(WHY is not None, reason=f"no headless browser here: {WHY}")


# --------------------------------------------------------------------------- the job list


def test_every_browser_experiment_is_listed_with_what_the_page_needs():
    source = jobs.NativeJobs()
    listed = check_jobs(source.jobs("quick"))
    assert listed[0]["id"] == "preview" and listed[0]["available"]
    measured = listed[1:]
    for name in jobs.EXPERIMENTS:
        exp = experiments.load(name)
        mine = [j for j in measured if j["experiment"] == name]
        # every point of every variant, unavailable ones too: a row says why, never a gap
        assert [j["point"] for j in mine] == [p.key for p in exp.points("quick")]
        for job in mine:
            assert job["warmup"] == exp.profiles["quick"].warmup
            assert job["repeats"] == exp.profiles["quick"].repeats
            assert job["stages"] == [s for s in results.STAGES if s in exp.stages
                                     and s != "frame"]
            assert job["frame"] == ("frame" in exp.stages)
            if job["variant"] in jobs.WEBGL2_VARIANTS[exp.workload]:
                assert job["available"] and job["reason"] == "", job
                assert job["columns"]["N"] > 0
            else:
                assert not job["available"]
                assert job["reason"].startswith("not available in WebGL2: needs ")
    by = {(j["experiment"], j["variant"]) for j in measured if j["available"]}
    assert ("marching_cubes", "classic") in by and ("marching_cubes", "geometry") not in by
    # the page's own tuning comes before the frame jobs whose best runs its choice
    tuning = [j for j in measured if j["experiment"] == jobs.TUNE]
    frame = [j for j in measured if j["experiment"] == "frame"]
    # both sorts WebGL2 runs, crossed with both values of each layout
    assert len(tuning) == 8 and measured.index(tuning[-1]) < measured.index(frame[0])
    assert all(j["available"] and not j["tuned"] for j in tuning)
    assert {j["point"].replace(f"variant={j['variant']} ", "variant=report ")
            for j in tuning} == {frame[0]["point"]}  # the frame's first point, its own name
    assert [j["variant"] for j in frame if j["tuned"]] == ["best"]
    assert any(j["variant"] == "best-reuse" and not j["available"] for j in frame)
    geometry = next(j for j in measured if j["variant"] == "geometry")
    assert geometry["reason"] == "not available in WebGL2: needs geometry shaders"
    update = next(j for j in measured if j["experiment"] == "update_vs_cells" and j["available"])
    assert {"N", "C", "scene", "query", "h", "neighbours", "coverage"} <= set(update["columns"])


def test_the_page_tunes_at_the_first_frame_point_it_can_run_or_its_best_says_why_not():
    listed = jobs.NativeJobs(["frame"], {"N": [100000, 2048], "S": 16}).jobs("default")[1:]
    tuning = [j for j in listed if j["experiment"] == jobs.TUNE]
    assert len(tuning) == 8 and {j["columns"]["N"] for j in tuning} == {2000}
    assert all(j["available"] and not j["tuned"] for j in tuning)
    best = {j["columns"]["N"]: j for j in listed if j["variant"] == "best"}
    assert best[2000]["available"] and not best[100000]["available"]
    alone = jobs.NativeJobs(["frame"], {"N": [100000], "S": 16}).jobs("default")[1:]
    assert not any(j["experiment"] == jobs.TUNE for j in alone)
    (best,) = [j for j in alone if j["variant"] == "best"]
    assert not best["available"] and "past this profile's browser cap" in best["reason"]


def test_a_capped_profile_lists_the_points_past_its_cap_with_the_cap():
    cap = jobs.BROWSER_CAPS["default"]
    listed = jobs.NativeJobs(["sorting", "marching_cubes", "incremental_sort"]).jobs(
        "default")[1:]
    past = [j for j in listed if cap.why_not(j["experiment"], j["columns"])]
    assert past and all(not j["available"] for j in past)
    bitonic = [j for j in past if j["variant"] in ("bitonic", "classic")]
    assert {j["experiment"] for j in bitonic} == {"sorting", "marching_cubes",
                                                   "incremental_sort"}
    assert all(str(cap) in j["reason"] for j in bitonic)
    assert max(j["columns"]["N"] for j in bitonic if j["experiment"] == "sorting") > cap.N
    assert {j["columns"]["config"] for j in listed} == {f"{cap} (profile default)"}
    assert any(j["available"] for j in listed)
    # the coherent sorts run on the dam-break at 64K; the drop's points are left out
    coherent = {(j["columns"]["scene"], j["columns"]["N"], j["variant"]): j["available"]
                for j in listed if j["experiment"] == "incremental_sort"}
    assert coherent[("dam-break", 65536, "incremental")] and coherent[
        ("dam-break", 65536, "bitonic")]
    assert not any(a for (scene, _, _), a in coherent.items() if scene == "drop")
    assert not coherent[("dam-break", 256000, "incremental")]  # past N <= 65536
    # field reuse's full field once (the same at every eps), its reuse at four eps
    assert not cap.why_not("field_reuse", {"N": 4096, "S": 16, "eps_h": 0.0}, "full")
    assert cap.why_not("field_reuse", {"N": 4096, "S": 16, "eps_h": 0.01}, "full")
    assert not cap.why_not("field_reuse", {"N": 4096, "S": 16, "eps_h": 0.01}, "reuse")
    assert cap.why_not("field_reuse", {"N": 4096, "S": 16, "eps_h": 0.03}, "reuse")
    assert cap.why_not("update_vs_cells", {"N": 4096, "C": 24}, "vertex")
    assert not cap.why_not("update_vs_cells", {"N": 4096, "C": 32}, "vertex")
    assert cap.why_not("frame", {"N": 65536, "S": 64}, "report-f16")
    assert not cap.why_not("frame", {"N": 65536, "S": 64}, "report")
    assert not cap.why_not("frame", {"N": 16000, "S": 64}, "report-f16")
    # three repetitions a job, after the profile's warm-ups
    default = experiments.load("update_vs_cells").profiles["default"]
    assert cap.settings(default).repeats == 3 and cap.settings(default).warmup == default.warmup


# --------------------------------------------------------------------------- the recorder


def test_the_recorder_refuses_what_webgl2_lacks_and_stops_with_its_block(ctx):
    from fluidbench.stages.mesh import GeometryMarchingCubes
    from fluidbench.stages.sort import CountingSort, gpu_sort

    assert gl.recorder() is None
    with gl.recording(gl.Recorder()), pytest.raises(gl.NotRecordable, match="compute shader"):
        gpu_sort(np.arange(64)[::-1], CountingSort)
    grid = SampleGrid.from_bounds((0, 0, 0), (1, 1, 1), 8)
    field = upload_field(np.linspace(-1, 1, grid.n), grid)
    geometry, frame = GeometryMarchingCubes(closed=True), Frame((16, 16))
    view = View.of_box((0, 0, 0), (1, 1, 1), 1.0, (0, 0, 0))
    try:
        with gl.recording(gl.Recorder()):
            with pytest.raises(gl.NotRecordable, match="geometry stage"):
                geometry.draw(field, grid, 0.0, frame, view)
            with pytest.raises(gl.NotRecordable, match="captured"):
                ClassicMarchingCubes(closed=True).capture(field, grid, 0.0)
        # nothing is recorded once the block ends
        assert gl.recorder() is None
    finally:
        for item in (field, geometry, frame):
            item.release()


def test_a_recorded_choose_runs_the_case_it_takes_and_records_every_case(ctx, rng,
                                                                         monkeypatch):
    """The incremental sort in vertex passes, recorded and not: the same passes run natively
    (the cases the host did not take are written down, not run), the same result, and the
    op lists every case of the sorter's with the one taken."""
    import moderngl

    from fluidbench.stages import State
    from fluidbench.stages.sort import IncrementalSortVertex, pairs_for

    runs = []
    transform = moderngl.VertexArray.transform
    monkeypatch.setattr(moderngl.VertexArray, "transform",
                        lambda self, *a, **k: (runs.append(1), transform(self, *a, **k))[1])
    n, n_keys = 3000, 400
    keys = rng.integers(0, n_keys, size=n)
    moved = keys.copy()
    moved[rng.choice(n, 40, replace=False)] += 1

    def second_sort(recorder):
        """Runs after the first (full) sort of ``keys``, and the sorter's result."""
        sorter = IncrementalSortVertex()
        pairs = gl.PingPong.like(len(pairs_for(keys)), 2, "u4")
        try:
            pairs.front.upload(pairs_for(keys))
            sorter.run(State(n=n, pairs=pairs))
            order = pairs.front.read()[:n, 1]
            pairs.front.upload(pairs_for(moved[order]))
            runs.clear()
            if recorder is None:
                sorter.run(State(n=n, pairs=pairs))
            else:
                with gl.recording(recorder):
                    sorter.run(State(n=n, pairs=pairs))
            return len(runs), pairs.front.read(), sorter.bounds, sorter.moved
        finally:
            pairs.release()
            sorter.release()

    plain = second_sort(None)
    recorder = gl.Recorder()
    recorded = second_sort(recorder)
    assert recorded[0] == plain[0] and plain[0] > 0
    np.testing.assert_array_equal(recorded[1], plain[1])
    (choose,) = [op for op in recorder.setup if op["op"] == "choose"]
    bounds, count = plain[2], plain[3]
    assert count == 40 and [c["upTo"] for c in choose["cases"]] == bounds
    assert choose["took"] == next(k for k, b in enumerate(bounds) if count <= b)
    assert len(recorder.routines) == len(bounds)  # each case's passes, written down once
    assert gl._running


def test_a_choose_refuses_what_its_cases_cannot_hold(ctx):
    counts = gl.GpuArray(4, 1, "u4")
    counts.upload(np.array([0, 0, 5, 0], dtype=np.uint32))
    recorder = gl.Recorder()
    with gl.recording(recorder):
        with pytest.raises(gl.NotRecordable, match="stage inside a case"):
            gl.choose(counts, 2, [0, 9], lambda k: recorder.stage("sort"))
        assert gl._running  # restored after the error
        with pytest.raises(gl.NotRecordable, match="array made inside a case"):
            gl.choose(counts, 2, [0, 9], lambda k: gl.GpuArray(1, 1) if k == 0 else None)
        with pytest.raises(gl.DeviceError, match="read 5, above every case"):
            gl.choose(counts, 2, [0, 4], lambda k: None)
        with pytest.raises(ValueError, match="element"):
            gl.choose(counts, 4, [0, 9], lambda k: None)
    counts.release()


def test_fresh_random_keys_are_a_random_pairs_op_not_their_bytes(ctx):
    exp = experiments.load("sorting")
    point = next(p for p in exp.points("quick") if p.variant == "bitonic")
    record = jobs.point_record(exp, point, warmup=1, repeats=2)
    assert len(record["repetitions"]) == 3 and record["format"] == "fluidbench-record/1"
    for ops in record["repetitions"]:
        first = ops[0]
        assert first["op"] == "random_pairs" and first["n"] == point.values["N"]
        assert first["keys"] == point.values["C"] ** 3
        assert [op["name"] for op in ops if op["op"] == "stage"] == ["sort", None]
    assert not any(op["op"] == "upload" for ops in record["repetitions"] for op in ops)


# --------------------------------------------------------------------------- native = page


def dam_break(n, sort="bitonic"):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", QueryCoverageWarning)
        return Scene.load("dam-break").scaled(n).without_surface().with_values(
            {"grid.sort": sort})


def decode(data, spec):
    """A results array's bytes, native or the page's, as (n, components) values."""
    dtype = {"f4": "<f4", "i4": "<i4", "u4": "<u4"}[spec["dtype"]]
    return np.frombuffer(data, dtype).reshape(spec["n"], spec["components"])


def replayed(page, tmp_path, records):
    """The page's results of each record, served as a job of its own: {job: {name: array}}."""
    listed = [web_fakes.job(name, "update_vs_cells", "vertex", [stage(record)], {"N": 1},
                            warmup=0, repeats=len(record["repetitions"]))
              for name, record in records.items()]
    with Server(web_fakes.FakeJobs(listed, records), tmp_path / "out", "quick", port=0) as app:
        state = open_page(page, app)
        assert state["phase"] == "done" and state["failed"] == 0, state["error"]
        out = {}
        for name, record in records.items():
            got = page.evaluate("(id) => window.fluidbench.results(id)", name)
            out[name] = {key: decode(base64.b64decode(got[key]), record["arrays"][index])
                         for key, index in record["results"].items()}
    return out


def stage(record):
    """The first stage a record times."""
    return next(op["name"] for ops in record["repetitions"] for op in ops
                if op["op"] == "stage" and op["name"])


def by_id(arrays):
    """Slot-order state arrays in particle-id order (two implementations may order the
    particles of one cell differently once a key changes)."""
    order = np.argsort(arrays["ids"][:, 0])
    return {name: arrays[name][order] for name in ("position", "velocity", "density")}


@needs_browser
@pytest.mark.parametrize("sort", ["bitonic", "incremental"])
def test_the_page_computes_what_the_native_pipeline_computed(ctx, page, tmp_path, sort):
    """The dam-break (the report's configuration: bitonic sort, corner8, vertex passes; and
    with the report's proposed incremental sort, whose network the host sizes from the moved
    count it reads back, op choose in the page) one step and 20 steps (past the step check and
    the walls' narrowing at step 16), natively and replayed in the page.

    After one step the sort and the index are integer work on identical inputs, so they are
    identical; positions agree within 1e-5 of the domain's extent and densities within 1e-4.
    After 20 steps the tolerance is rounding's: Mesa's llvmpipe and SwiftShader compile the
    same float32 expressions differently (fused multiply-adds, division by a reciprocal,
    pow and sqrt within a few ulps), so each step adds a few ulps to every coordinate, about
    1e-7 of the extent (measured: 6e-8 after 20 steps), and a particle's density, a sum of
    kernels of slope ~ 1 / h, moves by a few times that relative to rho0 (measured: 1.1e-6).
    1e-6 of the extent and 1e-5 of the density are ten times those; what a wrong or missing
    pass does is far more: gravity alone moves the fluid 0.5 g (20 dt)^2 = 2e-5 of it."""
    scene = dam_break(2000, sort)
    records, native = {}, {}
    for steps in (1, 20):
        records[f"steps{steps}"], raw = jobs.simulation_record(scene, 1, steps)
        record = records[f"steps{steps}"]
        native[f"steps{steps}"] = {name: decode(raw[name], record["arrays"][index])
                                   for name, index in record["results"].items()}
    assert any(op["op"] == "check" for op in records["steps20"]["repetitions"][0])
    chooses = [op for op in records["steps20"]["repetitions"][0] if op["op"] == "choose"]
    if sort == "incremental":  # a choice each step, among routines recorded once (two
        # sets: the pairs' ping-pong alternates between steps)
        cases = len(chooses[0]["cases"])
        assert len(chooses) == 20 and cases > 5
        assert len(records["steps20"]["routines"]) == 2 * cases
    else:
        assert not chooses
    page_side = replayed(page, tmp_path, records)
    extent = float(np.max(scene.domain.extent))

    one, want = page_side["steps1"], native["steps1"]
    np.testing.assert_array_equal(one["pairs"], want["pairs"])
    np.testing.assert_array_equal(one["cell_start"], want["cell_start"])
    np.testing.assert_array_equal(one["ids"], want["ids"])
    np.testing.assert_allclose(one["position"], want["position"], rtol=0, atol=1e-5 * extent)
    np.testing.assert_allclose(one["density"][:, 0], want["density"][:, 0], rtol=1e-4)
    np.testing.assert_array_equal(one["clock"], want["clock"])  # no step broke the bound

    got, want = by_id(page_side["steps20"]), by_id(native["steps20"])
    np.testing.assert_allclose(got["position"], want["position"], rtol=0, atol=1e-6 * extent)
    np.testing.assert_allclose(got["density"][:, 0], want["density"][:, 0], rtol=1e-5)
    moved = np.abs(want["position"] - native["steps1"]["position"][
        np.argsort(native["steps1"]["ids"][:, 0])]).max()
    assert moved > 10 * 1e-6 * extent  # the tolerance is far below what the steps did


@needs_browser
def test_the_page_takes_the_case_of_the_incremental_sort_the_native_host_took(ctx, page,
                                                                             tmp_path):
    """incremental_sort's quick point at twice the dam-break's dt, 0.05 s into its fall: the
    moved count picks the network's size every sort, and the page, reading the same count
    from its own passes, takes the same case every time (a larger case would sort as
    exactly, so only the cases taken tell a wrong reading from a right one)."""
    exp = experiments.load("incremental_sort")
    point = next(p for p in exp.points("quick")
                 if p.variant == "incremental" and p.values["dt_scale"] == 2.0)
    record = jobs.point_record(exp, point, warmup=1, repeats=3)
    ops = [op for part in (record["setup"], *record["repetitions"]) for op in part]
    took = [op["took"] for op in ops if op["op"] == "choose"]
    cases = len(next(op for op in ops if op["op"] == "choose")["cases"])
    # warm steps and repetitions: the first sort is the full one, the rest repairs of a few
    assert len(took) == point.values["warm_steps"] + 4 and took[0] == cases - 1
    assert len(set(took[1:])) >= 1 and all(0 < k < cases - 1 for k in took[1:])
    listed = [web_fakes.job("coherent", "incremental_sort", "incremental", ["sort"],
                            {"N": point.values["N"]}, warmup=0,
                            repeats=len(record["repetitions"]))]
    with Server(web_fakes.FakeJobs(listed, {"coherent": record}), tmp_path / "out", "quick",
                port=0) as app:
        state = open_page(page, app)
        assert state["phase"] == "done" and state["failed"] == 0, state["error"]
        chosen = page.evaluate("() => window.fluidbench.results('coherent')")["chosen"]
    assert chosen == took


@needs_browser
def test_the_page_steps_half_storage_as_its_float64_reference_says(ctx, rng, page, tmp_path):
    """gpu.storage = "f16" in the page: half-float textures filled from the float32 buffers,
    and beside the positions' and velocities' their float32 twins, which the integrator and
    the reorder read (the record's exact inputs).  How a driver rounds into half floats is
    its own (the page measures it, as gl.half_rounding does natively): one step of a jittered
    column agrees with the float64 step of exactly that rounding, within the native run's
    tolerance, and is far from the float32 step."""
    from conftest import held_f32
    from test_precision import jittered_column

    from fluidbench.stages.force import step_reference

    scene = jittered_column(rng)
    record, raw = jobs.simulation_record(scene, 1, 1)
    assert {a["storage"] for a in record["arrays"]} == {"f32", "f16"}
    exact = {name for ops in record["repetitions"] for op in ops if op["op"] == "pass"
             for name, source in op["inputs"].items() if source.get("exact")}
    assert {"u_position", "u_velocity"} <= exact
    native = by_id({name: decode(raw[name], record["arrays"][index])
                    for name, index in record["results"].items()})
    got = by_id(replayed(page, tmp_path, {"f16": record})["f16"])
    modes = {int(c): mode for c, mode in
             page.evaluate("() => window.fluidbench.state.half_rounding").items()}
    assert set(modes) == {1, 2, 4} and "unknown" not in modes.values(), modes
    half = {"position": modes[4], "velocity": modes[4], "density": modes[2]}
    local, velocities = held_f32(scene.positions - scene.domain.lo), held_f32(scene.velocities)
    ref = step_reference(scene, local, velocities, half=half,
                         density=(got["density"][:, 0], got["density"][:, 1]))
    np.testing.assert_allclose(got["density"][:, 0], ref["density"], rtol=1e-5)
    vscale = max(1.0, float(np.abs(ref["velocity"]).max()))
    np.testing.assert_allclose(got["velocity"][:, :3], ref["velocity"], rtol=0,
                               atol=2e-6 * vscale)
    np.testing.assert_allclose(got["position"][:, :3], ref["position"], rtol=0, atol=1e-6)
    full = step_reference(scene, local, velocities)
    assert np.abs(got["velocity"][:, :3] - full["velocity"]).max() > 100 * 2e-6 * vscale
    # and the rounding the page measured is the one it did: another is far off too
    other = "toward zero" if modes[4] == "nearest" else "nearest"
    wrong = step_reference(scene, local, velocities, density=(got["density"][:, 0],
                           got["density"][:, 1]), half={**half, "position": other})
    assert np.abs(got["velocity"][:, :3] - wrong["velocity"]).max() > 10 * 2e-6 * vscale
    if all(modes[c] == gl.half_rounding(c) for c in modes):  # the same rounding natively
        np.testing.assert_allclose(got["velocity"], native["velocity"], rtol=0,
                                   atol=2e-6 * vscale)


@needs_browser
def test_classic_marching_cubes_finds_the_same_triangles_on_the_same_field(ctx, page,
                                                                          tmp_path):
    """The field of a dam-break step, uploaded to both sides: the classify pass's cube index
    per cell, and so the triangle count, are the native one's (a comparison of phi with the
    iso value: no rounding to differ in)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", QueryCoverageWarning)
        scene = Scene.load("dam-break").scaled(2000).with_values({"surface.samples": 24})
    from fluidbench.pipeline import Simulation

    with Simulation(scene) as sim:
        sim.step(1)
        sim.prepare()
        values = sim.gpu.field.read()
    grid = SampleGrid.of_domain(scene.domain, 24)
    recorder, timer = gl.Recorder(), gl.StageTimer()
    mesher = ClassicMarchingCubes(scene)
    with gl.recording(recorder):
        field = upload_field(values, grid)
        frame = Frame((64, 48))
        recorder.repetition()
        timer.enabled = True
        with timer.stage("mesh"), frame.bound():
            frame.clear()
            mesher.draw(field, grid, mesher.iso, frame, View.of_box(
                (0, 0, 0), grid.upper - grid.origin, frame.aspect, (0, 0, 0)))
        frame.present()
        recorder.result("cubes", mesher.cubes)
    try:
        native_cubes = mesher.cubes.read()
        triangles = mesher.capture(field, grid, mesher.iso).n_triangles
    finally:
        for item in (field, frame, mesher):
            item.release()
    record = jobs.envelope(recorder)
    assert [op["op"] for op in record["repetitions"][0]] == [
        "stage", "clear", "pass", "sync", "draw", "stage", "present"]
    cubes = replayed(page, tmp_path, {"mesh": record})["mesh"]["cubes"][:, 0]
    np.testing.assert_array_equal(cubes, native_cubes)
    assert triangles > 100
    assert int(triangle_counts()[cubes].sum()) == triangles


# --------------------------------------------------------------------------- serve, native


@pytest.fixture(scope="module")
def served(reproduced):
    """``fluidbench serve --headless --profile quick`` with the native job source: the
    browser's part of conftest's quick reproduce (once a session), its output and folder."""
    return reproduced


def page_rows(out, name):
    """The browser's rows of an experiment (beside them, the native run's: test-device)."""
    rows = results.read_one(results.csv_path(out, name))
    assert set(rows["device"]) <= {"SwiftShader", "test-device"}
    return rows[rows["device"] == "SwiftShader"]


@needs_browser
def test_serve_headless_runs_every_browser_job_from_the_native_pipeline(served):
    result, out = served
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert any("stored" in line and "from SwiftShader" in line for line in lines), lines[-5:]
    for name in jobs.EXPERIMENTS:
        rows = page_rows(out, name)
        assert len(rows) and rows["renderer"].str.contains("SwiftShader").all()
        timed = rows[rows["ms"].notna()]
        untimed = rows[rows["ms"].isna()]
        assert untimed["note"].str.startswith("not available in WebGL2").all()
        exp = experiments.load(name)
        webgl2 = set(jobs.WEBGL2_VARIANTS[exp.workload]) & set(exp.variants)
        assert webgl2 and set(timed["variant"]) == webgl2
        assert (timed["ms"] > 0).all()
    # the rows of half storage say how this browser rounded into half floats
    frame = page_rows(out, "frame")
    half = frame["variant"] == "report-f16"
    assert frame[half]["note"].str.contains("half floats round here: 1 channel nearest").all()
    assert not frame[~half]["note"].fillna("").str.contains("half floats").any()


@needs_browser
def test_the_page_tunes_its_own_pipeline_and_its_best_runs_the_fastest(served):
    """Every combination of what WebGL2 runs is timed (experiment tune), and the frame
    experiment's best rows ran the one whose median frame was fastest, saying so."""
    from fluidbench import tune
    from fluidbench.bench.stats import summary

    result, out = served
    assert result.returncode == 0, result.stderr
    tuned = page_rows(out, "tune")
    frames = summary(tuned, "frame", ["config"])
    assert len(frames) == len(tune.combinations(tune.webgl2_knobs())) == 8
    assert set(frames["variant"]) == {f"{sort}+{keys}+{bounds}" for sort in
                                      ("bitonic", "incremental") for keys in ("linear", "morton")
                                      for bounds in ("domain", "fluid")}
    fastest = frames.loc[frames["median"].idxmin()]
    best = page_rows(out, "frame")
    best = best[best["variant"] == "best"]
    assert best["ms"].notna().all() and len(best) > 0
    config = fastest["config"]  # the quick profile has no browser cap to name first
    assert set(best["config"]) == {f"tuned in this browser: {config}"}, best["config"]
    assert "grid.keys=" in config and "backend=vertex" in config
    assert f"best here, as tuned in this browser: {fastest['variant']}" in result.stdout


@needs_browser
def test_the_rows_of_both_sides_describe_the_same_points(ctx, served, tmp_path):
    result, out = served
    assert result.returncode == 0, result.stderr
    for name, variant in (("update_vs_cells", "vertex"), ("scalar_field", "full")):
        harness.run(experiments.load(name), "quick", tmp_path, variants=[variant],
                    progress=False)
        native = results.read_one(results.csv_path(tmp_path, name))
        page = page_rows(out, name)
        page = page[page["variant"] == variant]
        columns = ["point", "N", "C", "S", "h", "neighbours"]
        want = native[columns].drop_duplicates().sort_values("point").reset_index(drop=True)
        got = page[columns].drop_duplicates().sort_values("point").reset_index(drop=True)
        assert len(want) == 2
        assert got.equals(want), (got, want)


@needs_browser
def test_the_pages_field_reuse_rows_carry_the_work_its_record_did(served):
    """field_reuse's page rows have the columns that describe the work (the tolerance, the
    samples recomputed, the error against the full field), from the native run of the
    record the page replayed: the same work, deterministic here, so they equal the native
    rows' of the same point, and the figure has the page's line on its eps axis."""
    result, out = served
    assert result.returncode == 0, result.stderr
    rows = results.read_one(results.csv_path(out, "field_reuse"))
    timed = rows[rows["ms"].notna()]
    columns = ["eps", "updated", "dphi"]
    reuse = timed[timed["variant"] == "reuse"]
    by_device = {device: mine.groupby("point")[columns].first()
                 for device, mine in reuse.groupby("device")}
    assert set(by_device) == {"SwiftShader", "test-device"}
    page, native = by_device["SwiftShader"], by_device["test-device"]
    assert len(page) == 2 and page["eps"].nunique() == 2 and page["updated"].notna().all()
    np.testing.assert_allclose(page.to_numpy(float), native.loc[page.index].to_numpy(float),
                               rtol=1e-6)


@needs_browser
def test_the_page_reuses_the_field_as_the_native_pipeline_does(ctx, rng, page, tmp_path):
    """Field reuse in vertex passes (the report's second proposal: the rasteriser's scatter of
    the cells a changed particle is or was in, the references carried by the reorder, then
    the field pass that keeps every sample no change reaches), four steps of a scene whose
    one half rests and whose other half is thrown, the field each step: the page marks the
    same cells as the native run (decisions far from eps: the thrown half moves 5e-4 a step
    against eps = 1e-4, the resting half by less than 1e-6), so it keeps the same samples;
    the samples it recomputes agree as the field of two float32 implementations does (1e-5
    of the field's largest value)."""
    from test_variants import surface_sim

    from fluidbench.stages.field import FieldReuseVertex

    recorder = gl.Recorder()
    with gl.recording(recorder), surface_sim(rng, reuse=1e-4) as sim:
        stage = sim.surface.field_stage
        assert isinstance(stage, FieldReuseVertex)
        for _ in range(4):
            recorder.repetition()
            sim.step(1)
        sim.check()
        arrays = {"field": sim.gpu.field, "marks": stage.arrays["marks"],
                  "near": stage.arrays["near"], "reference": stage.reference.front}
        native = {}
        for name, array in arrays.items():
            recorder.result(name, array)
            native[name] = decode(array.read().tobytes(), recorder.arrays[recorder.results[name]])
        assert 0 < stage.updated < sim.gpu.grid.n  # the resting half's samples were kept
    record = jobs.envelope(recorder)
    assert {f["format"] for f in record["frames"]} >= {"r32ui"}
    assert sum(op["op"] == "read" for ops in record["repetitions"] for op in ops) == 3
    got = replayed(page, tmp_path, {"reuse": record})["reuse"]
    for name in ("marks", "near"):
        np.testing.assert_array_equal(got[name], native[name])
    extent = float(np.max(sim.scene.domain.extent))
    np.testing.assert_allclose(got["reference"][:, :3], native["reference"][:, :3], rtol=0,
                               atol=1e-5 * extent)
    scale = np.abs(native["field"]).max()
    np.testing.assert_allclose(got["field"], native["field"], rtol=0, atol=1e-5 * scale)
