"""pytest-benchmark benchmark of the browser executor's own cost of a pass
(``pytest tests/benchmarks/test_bench_web.py --benchmark-only``), in this machine's headless
Chromium (WebGL2 on SwiftShader).

A round replays PASSES one-element passes of executor.js's overhead record, each its own
stage (the pass, its copy into the texture, a sync point), through the executor loaded once:
what the page adds to every pass of a record when the pass itself costs nothing.  The round's
time includes one call into the page; ``extra_info`` has the median of the executor's own
per-pass clock (what every posted row's note gives) and the round's time per pass.
"""

import pytest
import web_fakes

from fluidbench.web import headless
from fluidbench.web.server import Server

WHY = headless.unavailable()
pytestmark = pytest.mark.skipif(WHY is not None, reason=f"no headless browser here: {WHY}")

PASSES = 200

LOAD = """async (passes) => {
    const { Executor, overheadRecord } = await import('/executor.js');
    const executor = new Executor(document.getElementById('view').getContext('webgl2'));
    executor.load(overheadRecord(passes));
    executor.setup();
    window.bench = { executor, ms: [] };
    return executor.repetitions;
}"""

ROUND = """() => {
    const { executor, ms } = window.bench;
    for (let r = 0; r < executor.repetitions; r++) ms.push(executor.run(r)[0]);
}"""

MEDIAN = """async () => {
    const { median } = await import('/executor.js');
    return median(window.bench.ms);
}"""


def test_executor_overhead_per_pass(benchmark, page, tmp_path):
    with Server(web_fakes.FakeJobs([]), tmp_path / "out", "quick", port=0) as app:
        page.goto(app.url)
        assert page.evaluate(LOAD, PASSES) == PASSES
        benchmark.pedantic(lambda: page.evaluate(ROUND), rounds=10, warmup_rounds=1)
        in_page = page.evaluate(MEDIAN)
    renderer = page.evaluate("() => window.fluidbench.state.renderer")
    benchmark.extra_info.update({
        "passes_per_round": PASSES, "renderer": renderer,
        "executor_ms_per_pass_median": in_page,
        "round_ms_per_pass": 1e3 * benchmark.stats.stats.median / PASSES})
    assert in_page > 0
