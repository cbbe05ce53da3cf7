"""The beyond-the-report variants (issue 5) against the same references as the report's stages:
counting and incremental sorts, the compute-shader backend, Z-order keys."""

import numpy as np
import pytest

from fluidbench.gl import PingPong
from fluidbench.scan import gpu_exclusive_scan
from fluidbench.stages.index import cell_start_reference
from fluidbench.stages.sort import (
    CountingSort,
    IncrementalSort,
    gpu_sort,
    make_sort,
    pairs_for,
    sort_reference,
)

VARIANT_SORTS = [("bitonic", "compute"), ("counting", "vertex"), ("incremental", "vertex")]


def check_sorted(got_keys, perm, keys):
    want_keys, want_perm = sort_reference(keys)
    np.testing.assert_array_equal(got_keys, want_keys)
    np.testing.assert_array_equal(perm, want_perm)  # (key, slot) order: ties by slot


@pytest.mark.parametrize("n", [1, 5, 1023, 1024, 1025, 4097, 300_001])
def test_exclusive_scan(ctx, rng, n):
    values = rng.integers(0, 9, size=n).astype(np.uint32)
    want = np.concatenate([[0], np.cumsum(values)[:-1]]).astype(np.uint32)
    np.testing.assert_array_equal(gpu_exclusive_scan(values), want)


@pytest.mark.parametrize("method, backend", VARIANT_SORTS)
@pytest.mark.parametrize("n", [1, 2, 3, 511, 512, 513, 1023, 1025, 4096, 5000])
def test_sort_variants_random_keys(ctx, rng, method, backend, n):
    keys = rng.integers(0, max(2, n // 3), size=n)
    check_sorted(*gpu_sort(keys, method, backend), keys)


@pytest.mark.parametrize("method, backend", VARIANT_SORTS)
@pytest.mark.parametrize("kind", ["equal", "reversed", "sorted", "sparse"])
def test_sort_variants_edge_cases(ctx, rng, method, backend, kind):
    n = 2**12 + 1
    keys = {"equal": np.full(n, 7), "reversed": np.arange(n)[::-1].copy(),
            "sorted": np.arange(n), "sparse": rng.integers(0, 2**20, size=n)}[kind]
    check_sorted(*gpu_sort(keys, method, backend), keys)


def test_counting_sort_writes_cell_start(ctx, rng):
    n, n_keys = 3000, 500
    keys = rng.integers(0, n_keys, size=n)
    pairs = PingPong.like(len(pairs_for(keys)), 2, "u4")
    sorter = CountingSort(n_keys)
    pairs.front.upload(pairs_for(keys))
    sorter.sort(pairs, n, sorter.own_start)
    np.testing.assert_array_equal(sorter.own_start.read(),
                                  cell_start_reference(np.sort(keys), n_keys))
    pairs.release()


def coherent_steps(rng, sorter, n, n_keys, steps, move):
    """Drive a sort as the Simulation does: particles live in the order of the last sort,
    their keys are recomputed in that order; ``move(keys)`` gives the next step's keys."""
    keys = rng.integers(0, n_keys, size=n)
    pairs = PingPong.like(len(pairs_for(keys)), 2, "u4")
    try:
        for _ in range(steps):
            pairs.front.upload(pairs_for(keys))
            sorter.sort(pairs, n)
            out = pairs.front.read()[:n]
            check_sorted(out[:, 0].astype(np.int64), out[:, 1].astype(np.int64), keys)
            keys = move(keys[out[:, 1]])  # reorder: slot i now holds the i-th sorted particle
            yield sorter
    finally:
        pairs.release()


@pytest.mark.parametrize("n", [1, 2, 700, 5000, 20_000])
def test_incremental_sort_coherent_steps(ctx, rng, n):
    n_keys = max(1, n // 8)

    def move(keys):  # a few particles step to a neighbouring cell, one far away
        keys = keys.copy()
        step = rng.random(n) < 0.02
        keys[step] = np.clip(keys[step] + rng.choice([-1, 1], step.sum()), 0, n_keys - 1)
        keys[rng.integers(0, n)] = rng.integers(0, n_keys)
        return keys

    moved = [s.moved for s in coherent_steps(rng, IncrementalSort(), n, n_keys, 5, move)]
    assert moved[0] == n  # no previous order: the first sort is the full one
    if n >= 700:
        assert max(moved[1:]) < n // 4  # the later steps were repairs, not the fallback


def test_incremental_sort_teleport_falls_back(ctx, rng):
    n, n_keys = 6000, 900
    sorter = IncrementalSort()
    teleports = iter([False, False, True, False])
    fell_back = []
    for s in coherent_steps(rng, sorter, n, n_keys, 4,
                            lambda k: rng.integers(0, n_keys, size=n) if next(teleports) else k):
        fell_back.append(s.fell_back)
    # step 1 full (no history), step 2 nothing moved, step 3 every particle teleported
    assert fell_back == [True, False, False, True]


@pytest.mark.parametrize("limit", [0.0, 1.0])
def test_incremental_sort_limit_extremes(ctx, rng, limit):
    n, n_keys = 3000, 300

    def shuffle_some(keys):
        keys = keys.copy()
        idx = rng.integers(0, n, size=n // 3)
        keys[idx] = rng.integers(0, n_keys, size=idx.size)
        return keys

    for s in coherent_steps(rng, IncrementalSort(limit=limit), n, n_keys, 3, shuffle_some):
        assert s.passes > 0


def test_make_sort_rejects_unknown_name():
    with pytest.raises(ValueError, match="unknown sort"):
        make_sort("quick")
