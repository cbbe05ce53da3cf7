"""The page in this machine's headless Chromium (WebGL2 on SwiftShader), against the server
on 127.0.0.1 with the fake job source: it names the device, runs the jobs, posts their rows,
and its executor computes what the records' passes must.  Skipped where Chromium or
Playwright cannot be had (`make test` installs both)."""

from __future__ import annotations

import base64
import subprocess

import numpy as np
import pytest
import web_fakes
from conftest import FINISHED, PHONE, open_page
from web_fakes import ORANGE, PAIRS_KEYS, PAIRS_N, PAIRS_USED, VALUES, FakeJobs, job

from fluidbench.bench import results
from fluidbench.web import headless
from fluidbench.web.server import Server

WHY = headless.unavailable()
pytestmark = pytest.mark.skipif(WHY is not None, reason=f"no headless browser here: {WHY}")



def rows(app, experiment):
    path = results.csv_path(app.out, experiment)
    return results.read_one(path) if path.exists() else None


def test_the_page_runs_the_jobs_and_the_server_stores_their_rows(page, tmp_path):
    source = FakeJobs()
    with Server(source, tmp_path / "out", "quick", port=0) as app:
        state = open_page(page, app)
        assert state["phase"] == "done", state["error"]
        assert state["device"] == "SwiftShader" and "SwiftShader" in state["renderer"]
        assert page.inner_text("#device-name") == "SwiftShader"
        assert "Meets" in page.inner_text("#limits")
        assert state["overhead_ms"] > 0
        # SwiftShader's timer queries are a CPU's: wall clock, as llvmpipe's natively
        assert state["clock"] == "wall" and "software renderer" in state["clock_why"]
        assert page.inner_text("#clock").startswith("Clock: stages timed by the wall clock")
        assert app.stored_rows == state["rows"] == 2 + 1 + 4

        sorting = rows(app, "sorting")
        measured = sorting[sorting["variant"] == "bitonic"]
        assert measured["stage"].tolist() == ["sort", "sort"]
        assert measured["repeat"].tolist() == [0, 1] and (measured["ms"] > 0).all()
        assert set(sorting["device"]) == {"SwiftShader"} and set(measured["clock"]) == {"wall"}
        assert measured["renderer"].str.startswith("WebGL2 ").all()
        assert set(sorting["profile"]) == {"quick"} and set(sorting["commit"]) == {app.commit}
        assert measured["N"].tolist() == [web_fakes.N] * 2
        assert measured["note"].str.contains("executor overhead").all()
        assert len(set(sorting["run"])) == 1  # one run id for the page's run
        # the job WebGL2 cannot run is a row with its reason, not a missing row
        unavailable = sorting[sorting["variant"] == "counting"]
        assert len(unavailable) == 1 and unavailable["ms"].isna().all()
        assert unavailable["note"].tolist() == ["not available in WebGL2: needs compute shaders"]

        frame = rows(app, "frame")
        assert sorted(zip(frame["stage"], frame["repeat"], strict=True)) == \
            [("frame", 0), ("frame", 1), ("render", 0), ("render", 1)]
        assert ("record", "preview") in source.calls  # shown,
        assert "preview" not in set(frame["variant"])  # never posted
        assert (frame["ms"] > 0).all() and set(frame["triangles"]) == {1}

        # the executor's numbers are the passes' own: doubled bit for bit, pairs as drawn
        readback = page.evaluate("() => window.fluidbench.results('double')")
        doubled = np.frombuffer(base64.b64decode(readback["doubled"]), dtype=np.float32)
        np.testing.assert_array_equal(doubled.view(np.uint32), (VALUES * 2).view(np.uint32))
        pairs = np.frombuffer(base64.b64decode(readback["pairs"]), dtype=np.uint32)
        pairs = pairs.reshape(PAIRS_N, 2)
        np.testing.assert_array_equal(pairs[:, 1], np.arange(PAIRS_N))
        assert (pairs[:PAIRS_USED, 0] < PAIRS_KEYS).all()
        assert len(np.unique(pairs[:PAIRS_USED, 0])) > PAIRS_KEYS // 2  # drawn, not constant
        assert (pairs[PAIRS_USED:, 0] == 0xFFFFFFFF).all()

        # a phone's screen: the latest frame, the device, the progress, nothing wider
        shot = tmp_path / "page.png"
        page.screenshot(path=str(shot), full_page=False)
        assert page.evaluate("() => document.documentElement.scrollWidth") <= PHONE["width"]
        assert "Done: 7 rows stored in 3 batches" in page.inner_text("#status")
        assert page.inner_text("#results").count("stored") == 3
        box = page.locator("#view").bounding_box()
        assert box["y"] + box["height"] <= PHONE["height"] and box["width"] > 300
        image = page_pixels(shot)
        canvas = image[int(box["y"]) + 4:int(box["y"] + box["height"]) - 4,
                       int(box["x"]) + 4:int(box["x"] + box["width"]) - 4]
        orange = np.all(np.abs(canvas[..., :3].astype(int) - np.array(ORANGE) * 255) < 24,
                        axis=-1)
        assert 0.2 < orange.mean() < 0.8  # the triangle, on the frame's background


def test_the_page_runs_a_tuned_job_with_its_fastest_tune_job(page, tmp_path):
    source = FakeJobs(web_fakes.tuned_jobs())
    with Server(source, tmp_path / "out", "quick", port=0) as app:
        state = open_page(page, app)
        assert state["phase"] == "done" and state["failed"] == 0, state["error"]
        tuned = rows(app, "tune")
        frames = tuned[tuned["stage"] == "frame"].groupby("variant")["ms"].median()
        fastest = {"one": "tune.0", "two": "tune.1"}[frames.idxmin()]
        assert ("record", "best", fastest) in source.calls
        assert state["tuned"]["id"] == fastest and state["tuned"]["ms"] == frames.min()
        best = rows(app, "frame")
        want = f"tuned in this browser: fake={frames.idxmin()}"
        assert set(best["config"]) == {want} and best["ms"].notna().all()
        assert page.inner_text("#tuned").startswith(
            f"Tuned: best here, as tuned in this browser: {frames.idxmin()}")


def test_a_tuned_job_without_a_tuning_that_ran_gets_rows_saying_so(page, tmp_path):
    listed = web_fakes.tuned_jobs()
    for spec in listed[:2]:
        spec.update(available=False, reason="not available in WebGL2: a test's")
    with Server(FakeJobs(listed), tmp_path / "out", "quick", port=0) as app:
        state = open_page(page, app)
        assert state["phase"] == "done" and state["failed"] == 1
        best = rows(app, "frame")
        assert best["ms"].isna().all()
        assert set(best["note"]) == {"no tuning ran on this device, so there is no best to run"}


def test_the_gpu_clock_is_taken_only_where_it_passes_calibration(page, tmp_path):
    """The timer-query path, forced on SwiftShader (which has EXT_disjoint_timer_query_webgl2):
    the calibration decides the clock, and every row says which clock it has (the whole
    frame's always the wall's)."""
    with Server(FakeJobs(), tmp_path / "out", "quick", port=0) as app:
        state = open_page(page, app, "autorun=1&results=1&gpuclock=force")
        assert state["phase"] == "done", state["error"]
        sorting = rows(app, "sorting")
        measured = sorting[sorting["variant"] == "bitonic"]
        frame = rows(app, "frame")
        assert set(frame[frame["stage"] == "frame"]["clock"]) == {"wall"}  # always the wall's
        if state["clock"] == "gpu":
            assert state["clock_why"] == "calibrated"
            assert set(measured["clock"]) == {"gpu"}
            assert set(frame[frame["stage"] == "render"]["clock"]) == {"gpu"}
        else:
            assert "calibration pass" in state["clock_why"] or "no reading" in state["clock_why"]
            assert set(measured["clock"]) == {"wall"}
        assert page.inner_text("#clock").startswith("Clock: stages timed by the ")


def test_the_executor_reads_the_gpu_clock_per_stage(page, tmp_path):
    """One heavy pass and one light pass, each its own stage, timed by the timer queries:
    the heavy stage reads longer, each reading is positive, together they stay below the wall
    clock's whole repetition (plus the clocks' slack), and a second read of the same
    repetition is null."""
    with Server(FakeJobs(), tmp_path / "out", "quick", port=0) as app:
        page.goto(f"{app.url}")
        got = page.evaluate("""async () => {
            const { Executor, overheadRecord } = await import('/executor.js');
            const gl = document.getElementById('view').getContext('webgl2');
            const executor = new Executor(gl);
            if (!executor.timer) return null;
            const heavy = overheadRecord(1, 1 << 18, 16), light = overheadRecord(1, 1, 0);
            heavy.programs.push(light.programs[0]);
            heavy.arrays.push({ ...light.arrays[1], label: "small" });
            const rep = heavy.repetitions[0];
            rep.push({ op: "stage", name: "light" },
                     { op: "pass", program: 1, count: 1, inputs: { u_in: { array: 0 } },
                       outputs: [2], uniforms: {} }, { op: "sync", array: 2 });
            executor.load(heavy);
            executor.setup();
            const wall = Array.from(executor.run(0, true));
            const total = executor.total;
            let gpu = null;
            for (let k = 0; gpu === null && k < 50; k++) {
                await new Promise((r) => setTimeout(r, 5));
                gpu = executor.gpuTimes();
            }
            const again = executor.gpuTimes();
            return { stages: executor.stages, wall, total, gpu: gpu && Array.from(gpu), again };
        }""")
        if got is None:
            pytest.skip("this Chromium has no EXT_disjoint_timer_query_webgl2")
        assert got["stages"] == ["pass", "light"]
        assert got["gpu"] is not None, "no timer reading after 250 ms"
        heavy, light = got["gpu"]
        assert heavy > light >= 0 and heavy > 0
        assert got["again"] is None  # a repetition's readings are read once
        # the GPU's work lies between the repetition's sync points: its readings add up to
        # less than the wall clock's whole repetition, within the clocks' slack (measured on
        # SwiftShader: 37 ms of readings in a 43 ms repetition)
        assert heavy + light < 1.25 * got["total"]


def page_pixels(path):
    from matplotlib.image import imread

    return (imread(path) * 255).round().astype(np.uint8)


def test_a_lost_context_stops_the_page_and_posts_nothing(page, tmp_path):
    slow = [job("double", "sorting", "bitonic", ["sort"], {"N": web_fakes.N}, warmup=0,
                repeats=400)]
    with Server(FakeJobs(slow), tmp_path / "out", "quick", port=0) as app:
        page.goto(f"{app.url}?autorun=1")
        page.wait_for_function("() => window.fluidbench?.state?.repetition >= 3",
                               timeout=60_000)
        progress = page.inner_text("#progress")  # the experiment, point, repetition, time left
        assert "sorting · variant=bitonic" in progress and "of 400" in progress
        assert "left" in progress
        page.evaluate("""() => document.getElementById('view').getContext('webgl2')
                                   .getExtension('WEBGL_lose_context').loseContext()""")
        page.wait_for_function(FINISHED, timeout=60_000)
        state = page.evaluate("() => window.fluidbench.state")
        assert state["phase"] == "failed" and "context was lost" in state["error"]
        assert "context was lost" in page.inner_text("#status")
        assert state["rows"] == 0 and app.stored_rows == 0
        assert rows(app, "sorting") is None


def test_a_device_short_of_a_limit_is_told_which_and_nothing_runs(page, tmp_path):
    page.add_init_script("""(() => {
        const get = WebGL2RenderingContext.prototype.getParameter;
        WebGL2RenderingContext.prototype.getParameter = function (name) {
            return name === this.MAX_TEXTURE_SIZE ? 1024 : get.call(this, name);
        };
    })()""")
    source = FakeJobs()
    with Server(source, tmp_path / "out", "quick", port=0) as app:
        state = open_page(page, app)
        assert state["phase"] == "failed"
        assert "MAX_TEXTURE_SIZE is 1024, the pipeline needs 2048" in page.inner_text("#limits")
        assert page.locator("#run").is_disabled()
        assert not any(call == "record" for call, _ in source.calls)
        assert app.stored_rows == 0


RENDERERS = {
    "ANGLE (ARM, Mali-G710, OpenGL ES 3.2)": "Mali-G710",
    "ANGLE (Qualcomm, Adreno (TM) 740, OpenGL ES 3.2)": "Adreno 740",
    "Apple GPU": "Apple GPU",
    "ANGLE (Apple, ANGLE Metal Renderer: Apple M2, Unspecified Version)": "Apple M2",
    "ANGLE (NVIDIA, NVIDIA GeForce RTX 3080 (0x00002206) Direct3D11 vs_5_0 ps_5_0, D3D11)":
        "NVIDIA GeForce RTX 3080",
    "Mali-G78, or similar": "Mali-G78",
    "ANGLE (Google, Vulkan 1.3.0 (SwiftShader Device (Subzero) (0x0000C0DE)), SwiftShader "
    "driver)": "SwiftShader",
}


def test_the_device_column_is_the_gpu_name(page, tmp_path):
    with Server(FakeJobs([]), tmp_path / "out", "quick", port=0) as app:
        page.goto(app.url)
        names = page.evaluate("""async (renderers) => {
            const { deviceName } = await import('/executor.js');
            return renderers.map(deviceName);
        }""", list(RENDERERS))
    assert dict(zip(RENDERERS, names, strict=True)) == RENDERERS


def test_a_job_this_device_cannot_run_gets_rows_with_the_reason(page, tmp_path):
    broken = web_fakes.double_record(3)
    broken["programs"][0]["vertex"] = broken["programs"][0]["vertex"].replace("v_out =", "v_out")
    jobs = [job("compile", "sorting", "bitonic", ["sort"], {"N": 1}),
            job("huge", "sorting", "bitonic", ["sort"], {"N": 1 << 25}),
            job("double", "sorting", "bitonic", ["sort"], {"N": web_fakes.N})]
    source = FakeJobs(jobs, {"compile": broken, "huge": web_fakes.too_big()})
    with Server(source, tmp_path / "out", "quick", port=0) as app:
        state = open_page(page, app)
        assert state["phase"] == "done" and state["failed"] == 2
        sorting = rows(app, "sorting")
        notes = dict(zip(sorting["N"], sorting["note"], strict=True))
        assert "does not compile here" in notes[1]
        assert "no record" in notes[1 << 25] and "exceed the device's limit" in notes[1 << 25]
        assert sorting.loc[sorting["N"] != web_fakes.N, "ms"].isna().all()
        assert (sorting.loc[sorting["N"] == web_fakes.N, "ms"] > 0).all()


def test_resume_skips_what_this_device_measured(page, tmp_path):
    out = tmp_path / "out"
    with Server(FakeJobs(), out, "quick", port=0) as app:
        assert open_page(page, app)["phase"] == "done"
    source = FakeJobs()
    with Server(source, out, "quick", port=0, resume=True) as app:
        state = open_page(page, app)
        # every job is done: the measured ones and the one posted with its note, no time
        assert state["phase"] == "done" and state["rows"] == 0
        assert page.inner_text("#results").count("already measured here") == 3
        assert [job for call, job in source.calls if call == "record"] == ["preview"]
    assert len(results.read_one(out / "data" / "sorting.csv")) == 3


def test_resume_runs_the_tuning_again_only_with_the_jobs_that_run_its_choice(page, tmp_path):
    out = tmp_path / "out"
    with Server(FakeJobs(web_fakes.tuned_jobs()), out, "quick", port=0) as app:
        assert open_page(page, app)["phase"] == "done"

    def done():
        with Server(FakeJobs(web_fakes.tuned_jobs()), out, "quick", port=0,
                    resume=True) as app:
            return {job["id"]: job["done"] for job in app.job_list("SwiftShader")["jobs"]}

    assert done() == {"tune.0": True, "tune.1": True, "best": True}
    # without the best rows, the tuning is measured again beside them: one run
    (out / "data" / "frame.csv").unlink()
    assert done() == {"tune.0": False, "tune.1": False, "best": False}


def serve(tmp_path, fake, *args):
    return subprocess.run(web_fakes.serve_argv(fake, "--port", "0", *args), capture_output=True,
                          text=True, timeout=180, cwd=tmp_path)


def test_serve_headless_runs_the_page_and_exits_0_once_every_row_is_stored(tmp_path):
    out = tmp_path / "out"
    result = serve(tmp_path, "FakeJobs", "--headless", "--profile", "quick", "--out", str(out))
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert sum(line.startswith("job ") for line in lines) == 3  # one line a job
    assert "stored 7 rows in 3 batches from SwiftShader" in lines[-1]
    assert any("executor overhead" in line for line in lines)
    assert len(results.read_one(out / "data" / "sorting.csv")) == 3
    assert len(results.read_one(out / "data" / "frame.csv")) == 4


def test_serve_headless_with_a_failing_page_exits_2_with_one_line(tmp_path):
    result = serve(tmp_path, "broken", "--headless", "--out", str(tmp_path / "out"))
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stderr, result.stderr
    assert "the page failed" in lines[0] and "unknown op \"frobnicate\"" in lines[0]
    assert not (tmp_path / "out" / "data" / "sorting.csv").exists()
