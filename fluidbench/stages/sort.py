"""Stages 1-2: cell key per particle, then sort of (cell key, slot) pairs (report section 2.1).

The report sorts with a bitonic network: O(log^2 P) passes over P = next power of two >= N,
one vertex-shader invocation per element per pass.  After the sort a reorder pass gathers the
particles into sorted order so that each cell's particles are contiguous.
"""

from __future__ import annotations

import numpy as np

from fluidbench.gl import GpuArray, Pass, PingPong

PAD_KEY = np.uint32(0xFFFFFFFF)


def next_pow2(n: int) -> int:
    return 1 << max(0, int(n - 1).bit_length())


def bitonic_passes(n: int, fuse: int = 1) -> int:
    """Passes of the network for n keys with ``fuse`` steps per pass (1: L(L+1)/2)."""
    levels = next_pow2(n).bit_length() - 1
    return sum(-(-stage // fuse) for stage in range(1, levels + 1))


def sort_reference(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sorted keys and the permutation, ties broken by slot (as the GPU orders pairs)."""
    keys = np.asarray(keys)
    order = np.argsort(keys, kind="stable")
    return keys[order], order


def pairs_for(keys: np.ndarray) -> np.ndarray:
    """(key, slot) pairs padded to a power of two with keys above every real key."""
    n = len(keys)
    size = next_pow2(n)
    pairs = np.empty((size, 2), dtype=np.uint32)
    pairs[:, 0] = PAD_KEY
    pairs[:n, 0] = np.asarray(keys, dtype=np.uint32)
    pairs[:, 1] = np.arange(size, dtype=np.uint32)
    return pairs


class BitonicSort:
    """The report's sort: the full bitonic network every step, whatever the input order.

    ``fuse`` consecutive steps of a merge stage run in one pass (see bitonic_step.glsl); the
    network is unchanged, there are just fewer transform-feedback round trips.
    """

    name = "bitonic"

    def __init__(self, fuse: int = 2) -> None:
        if fuse not in (1, 2):
            raise ValueError("fuse must be 1 or 2 steps per pass")
        self.steps = {levels: Pass("bitonic_step", {"LEVELS": levels}, ["v_pair"])
                      for levels in range(1, fuse + 1)}
        self.fuse = fuse
        self.passes = 0

    def sort(self, pairs: PingPong, n: int) -> None:
        """Sort ``pairs.front`` (padded to a power of two) in place; result in ``pairs.front``."""
        size = next_pow2(n)
        self.passes = 0
        stage = 1
        while (1 << stage) <= size:
            step = stage - 1  # log2 of the compare distance, from k/2 down to 1
            while step >= 0:
                levels = min(self.fuse, step + 1)
                shift = step - levels + 1
                self.steps[levels].run(size, pairs.back, {"u_pairs": pairs.front},
                                       u_k=1 << stage, u_shift=shift)
                pairs.swap()
                self.passes += 1
                step -= levels
            stage += 1


SORTS = {"bitonic": BitonicSort}


def make_sort(name: str, **options: int) -> BitonicSort:
    return SORTS[name](**options)


class CellKeys:
    """Stage 1 (calcHash): pairs[i] = (cell key of particle in slot i, i), padded."""

    def __init__(self, defines: dict[str, object]) -> None:
        self.pass_ = Pass("cell_keys", defines, ["v_pair"])

    def run(self, position: GpuArray, pairs: GpuArray, n: int) -> None:
        self.pass_.run(pairs.n, pairs, {"u_position": position}, u_count=n)


class Reorder:
    """Gather position, velocity and id into the order of the sorted pairs."""

    def __init__(self) -> None:
        self.pass_ = Pass("reorder", None, ["v_position", "v_velocity", "v_id"], "separate")

    def run(self, pairs: GpuArray, position: PingPong, velocity: PingPong, ids: PingPong,
            n: int) -> None:
        self.pass_.run(n, [position.back, velocity.back, ids.back],
                       {"u_pairs": pairs, "u_position": position.front,
                        "u_velocity": velocity.front, "u_ids": ids.front})
        position.swap()
        velocity.swap()
        ids.swap()


def gpu_sort(keys: np.ndarray, method: str = "bitonic",
             **options: int) -> tuple[np.ndarray, np.ndarray]:
    """Sort keys on the GPU alone (for tests and benchmarks): sorted keys and permutation."""
    keys = np.asarray(keys)
    if keys.ndim != 1 or keys.size == 0:
        raise ValueError("keys must be a non-empty 1-D array")
    if keys.min() < 0 or keys.max() >= int(PAD_KEY):
        raise ValueError("keys must lie in [0, 2^32 - 1)")
    pairs = pairs_for(keys)
    buffers = PingPong.like(len(pairs), 2, "u4")
    try:
        buffers.front.upload(pairs)
        make_sort(method, **options).sort(buffers, len(keys))
        out = buffers.front.read()[: len(keys)]
    finally:
        buffers.release()
    return out[:, 0].astype(np.int64), out[:, 1].astype(np.int64)
