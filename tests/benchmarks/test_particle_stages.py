"""pytest-benchmark benchmarks of the particle stages, through the same workloads as the
experiments (``pytest tests/benchmarks --benchmark-only``; compare runs with
``pytest-benchmark compare``).  Each round gets fresh inputs from the workload's setup."""

import pytest

from fluidbench.bench import catalog

SIM = {"scene": "drop", "query": "corner8", "C": 32}


def _bench(benchmark, family, variant, params, rounds=5):
    workload = catalog.make(family, variant, params)
    try:
        benchmark.extra_info.update({"family": family, "variant": variant, **workload.info()})
        benchmark.pedantic(workload.run, setup=workload.setup, rounds=rounds, warmup_rounds=1)
    finally:
        workload.close()


@pytest.mark.parametrize("n", [1 << 14, 1 << 16, 1 << 18])
def test_sort(benchmark, ctx, n):
    _bench(benchmark, "sort", "bitonic", {"N": n, "C": 32})


@pytest.mark.parametrize("cells", [16, 64])
def test_index(benchmark, ctx, cells):
    _bench(benchmark, "index", "binary-search", {"N": 1 << 16, "C": cells})


@pytest.mark.parametrize("n", [1 << 14, 1 << 16])
def test_update_step(benchmark, ctx, n):
    _bench(benchmark, "update", "vertex", {**SIM, "N": n})
