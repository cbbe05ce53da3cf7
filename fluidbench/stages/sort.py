"""Stages 1-2: cell key per particle, then sort of (cell key, slot) pairs (report section 2.1).

The report sorts with a bitonic network: O(log^2 P) passes over P = next power of two >= N,
one vertex-shader invocation per element per pass.  After the sort a reorder pass gathers the
particles into sorted order so that each cell's particles are contiguous.
"""

from __future__ import annotations

from typing import Protocol

import moderngl
import numpy as np

from fluidbench.gl import LOCAL_SIZE, GpuArray, Kernel, Pass, PingPong, Storage, context
from fluidbench.scan import ExclusiveScan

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
    writes_cell_start = False

    def __init__(self, fuse: int = 2) -> None:
        if fuse not in (1, 2):
            raise ValueError("fuse must be 1 or 2 steps per pass")
        self.steps = {levels: Pass("bitonic_step", {"LEVELS": levels}, ["v_pair"])
                      for levels in range(1, fuse + 1)}
        self.fuse = fuse
        self.passes = 0

    def sort(self, pairs: PingPong, n: int, cell_start: GpuArray | None = None) -> None:
        """Sort ``pairs.front`` (padded to a power of two) in place; result in ``pairs.front``.

        Every sort has this interface; one with ``writes_cell_start`` also fills ``cell_start``.
        """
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

    def release(self) -> None:
        """Its passes hold no buffers."""


class BitonicNetwork:
    """The bitonic network as compute kernels, in place on a storage buffer of ``capacity``
    pairs (a power of two); see bitonic_compute.glsl for the shared-memory blocks."""

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self.block = min(2 * LOCAL_SIZE, capacity)
        local = {"LOCAL_SIZE": max(1, self.block // 2)}
        self.kernels = {"sort": Kernel("bitonic_compute", {"LOCAL_SORT": 1, **local}),
                        "merge": Kernel("bitonic_compute", {"LOCAL_MERGE": 1, **local}),
                        "step": Kernel("bitonic_compute")}

    def schedule(self, size: int) -> list[tuple[str, int, int]]:
        """(kernel, k, j) of every dispatch that sorts ``size`` (a power of two) pairs."""
        if size < 2:
            return []
        passes = [("sort", self.block, 0)]
        k = 2 * self.block
        while k <= size:
            j = k >> 1
            while j >= self.block:
                passes.append(("step", k, j))
                j >>= 1
            passes.append(("merge", k, 0))
            k <<= 1
        return passes

    def pairs_per_group(self, kernel: str) -> int:
        return 2 * LOCAL_SIZE if kernel == "step" else self.block

    def run(self, pairs: Storage, size: int) -> int:
        """Sort the first ``size`` pairs; returns the number of dispatches."""
        passes = self.schedule(size)
        for kernel, k, j in passes:
            if kernel == "step":
                self.kernels[kernel].run(size // 2, {0: pairs}, u_k=k, u_j=j)
            else:
                self.kernels[kernel].run(size, {0: pairs}, groups=size // self.block, u_k=k)
        return len(passes)

    def run_indirect(self, pairs: Storage, plan: moderngl.Buffer, offset: int) -> None:
        """The passes of a sort of ``capacity`` pairs, each dispatch's work-group count read
        from ``plan`` (three uints a pass from ``offset``): a count of zero skips a pass."""
        for p, (kernel, k, j) in enumerate(self.schedule(self.capacity)):
            self.kernels[kernel].run_indirect(plan, offset + 12 * p, {0: pairs},
                                              u_k=k, u_j=j, u_count=self.capacity // 2)


class BitonicSortCompute:
    """The report's network (``bitonic``) as compute kernels: the compute backend's sort."""

    name = "bitonic"
    writes_cell_start = False

    def __init__(self, n_keys: int = 0) -> None:
        self.network: BitonicNetwork | None = None
        self.passes = 0

    def sort(self, pairs: PingPong, n: int, cell_start: GpuArray | None = None) -> None:
        size = next_pow2(n)
        if self.network is None or self.network.capacity != size:
            self.network = BitonicNetwork(size)
        self.passes = self.network.run(pairs.front, size)
        pairs.front.sync()

    def release(self) -> None:
        """The network's kernels hold no buffers."""


class CountingSort:
    """Counting sort (atomic count per cell, exclusive scan, scatter, stable re-rank): the
    binning of current GPU fluid codes.  Its scan is the cell-start index, so it writes
    ``cell_start`` when handed one (``writes_cell_start``) and the index pass is not needed."""

    name = "counting"
    writes_cell_start = True

    def __init__(self, n_keys: int) -> None:
        if n_keys < 1:
            raise ValueError("the counting sort needs the number of keys (n_keys >= 1)")
        self.n_keys = n_keys
        self.fill = Kernel("fill")
        self.count = Kernel("counting_sort", {"COUNT": 1})
        self.scatter = Kernel("counting_sort", {"SCATTER": 1})
        self.stabilise = Kernel("counting_sort", {"STABILISE": 1})
        self.scan = ExclusiveScan(n_keys + 1)
        self.own_start = GpuArray(n_keys + 1, 1, "i4")
        self.rank: moderngl.Buffer | None = None
        self.passes = 0

    def sort(self, pairs: PingPong, n: int, cell_start: GpuArray | None = None) -> None:
        start = cell_start or self.own_start
        if start.n != self.n_keys + 1:
            raise ValueError(f"cell_start has {start.n} entries, the sort {self.n_keys + 1}")
        if self.rank is None or self.rank.size < n * 4:
            self.rank = context().buffer(reserve=n * 4)
        self.fill.run(self.n_keys + 1, {0: start}, u_value=0)
        self.count.run(n, {0: pairs.front, 1: start, 2: self.rank})
        self.scan.run(start.buffer, self.n_keys + 1)
        self.scatter.run(n, {0: pairs.front, 1: start, 2: self.rank, 3: pairs.back})
        # the padding above n is already in place in front, which receives the final order
        self.stabilise.run(n, {0: pairs.back, 1: start, 3: pairs.front})
        self.passes = 5 + self.scan.dispatches(self.n_keys + 1)
        pairs.front.sync()

    def release(self) -> None:
        self.own_start.release()
        self.scan.release()
        if self.rank is not None:
            self.rank.release()
            self.rank = None


class IncrementalSort:
    """The report's proposed incremental sort, exact (see incremental_sort.glsl): only the
    pairs whose key changed since the last sort are sorted, then merged with the rest; when
    more than ``limit`` (a fraction of N) moved, it sorts all pairs with the same network.

    The repair is sized on the GPU (indirect dispatch), so nothing is read back in a step;
    ``moved``, ``fell_back`` and ``passes`` read the plan back and are for after the step.
    """

    name = "incremental"
    writes_cell_start = False

    def __init__(self, n_keys: int = 0, limit: float = 0.25) -> None:
        if not 0.0 <= limit <= 1.0:
            raise ValueError(f"limit must lie in [0, 1], got {limit}")
        self.limit = limit
        self.kernels = {stage: Kernel("incremental_sort", {stage: 1})
                        for stage in ("MARK", "PLAN", "SPLIT", "MERGE")}
        self.n = self.size = 0
        self.owned: list[moderngl.Buffer] = []

    def _allocate(self, n: int) -> None:
        self.release()
        ctx = context()
        size = next_pow2(n)
        self.n, self.size = n, size
        self.network = BitonicNetwork(size)
        schedule = self.network.schedule(size)
        self.schedule = ctx.buffer(np.array(
            [(k, self.network.pairs_per_group(kernel)) for kernel, k, _ in schedule] or [(0, 1)],
            dtype=np.uint32).tobytes())
        self.n_passes = len(schedule)
        # no previous order yet: every key counts as moved, so the first sort is the full one
        self.previous_key = ctx.buffer(np.full(n, PAD_KEY, dtype=np.uint32).tobytes())
        self.flags = ctx.buffer(reserve=(n + 1) * 4)
        self.moved_pairs = ctx.buffer(reserve=size * 8)
        self.kept_pairs = ctx.buffer(reserve=n * 8)
        self.plan = ctx.buffer(reserve=(4 + 3 * max(1, self.n_passes)) * 4)
        self.scan = ExclusiveScan(n + 1)
        self.owned = [self.schedule, self.previous_key, self.flags, self.moved_pairs,
                      self.kept_pairs, self.plan]

    def release(self) -> None:
        for buf in self.owned:
            buf.release()
        if self.owned:
            self.scan.release()
        self.owned = []
        self.n = self.size = 0

    def sort(self, pairs: PingPong, n: int, cell_start: GpuArray | None = None) -> None:
        if n != self.n:
            self._allocate(n)
        buffers = {0: pairs.front, 1: self.previous_key, 2: self.flags, 3: self.moved_pairs,
                   4: self.kept_pairs, 5: pairs.back, 6: self.plan, 7: self.schedule}
        uniforms = {"u_n": n, "u_limit": int(self.limit * n), "u_block": self.network.block,
                    "u_passes": self.n_passes}
        k = self.kernels
        k["MARK"].run(n, buffers, **uniforms)
        self.scan.run(self.flags, n + 1)
        k["PLAN"].run(1, buffers, **uniforms)
        k["SPLIT"].run(self.size, buffers, **uniforms)
        self.network.run_indirect(self.moved_pairs, self.plan, 16)
        k["MERGE"].run(self.size, buffers, **uniforms)
        pairs.swap()
        pairs.front.sync()

    def _plan(self) -> np.ndarray:
        return np.frombuffer(self.plan.read(), dtype=np.uint32)

    @property
    def moved(self) -> int:
        """Pairs whose key changed in the last sort (a read-back: call after the step)."""
        return int(self._plan()[0])

    @property
    def fell_back(self) -> bool:
        return bool(self._plan()[1])

    @property
    def passes(self) -> int:
        """Dispatches that did work in the last sort (a read-back: call after the step)."""
        if not self.size:
            return 0
        groups = self._plan()[4:4 + 3 * self.n_passes:3]
        return 4 + self.scan.dispatches(self.n + 1) + int(np.count_nonzero(groups))


SORTS = {"bitonic": BitonicSort, "counting": CountingSort, "incremental": IncrementalSort}
#: the compute backend's sorts; the counting and incremental sorts are compute kernels anyway
COMPUTE_SORTS = {**SORTS, "bitonic": BitonicSortCompute}


class Sort(Protocol):
    """The interface every sort implements (a variant is chosen by name, ``[grid] sort``)."""

    name: str
    writes_cell_start: bool

    @property
    def passes(self) -> int: ...

    def sort(self, pairs: PingPong, n: int, cell_start: GpuArray | None = None) -> None: ...

    def release(self) -> None: ...


def make_sort(name: str, n_keys: int = 0, backend: str = "vertex", **options: float) -> Sort:
    """The sort called ``name`` (``[grid] sort``) for the backend (``vertex`` or ``compute``)."""
    registry = COMPUTE_SORTS if backend == "compute" else SORTS
    if name not in registry:
        raise ValueError(f"unknown sort {name!r}; expected one of {', '.join(registry)}")
    if name == "bitonic" and backend == "vertex":
        return BitonicSort(**options)  # type: ignore[arg-type]
    return registry[name](n_keys, **options)


class CellKeys:
    """Stage 1 (calcHash): pairs[i] = (cell key of particle in slot i, i), padded."""

    def __init__(self, defines: dict[str, object]) -> None:
        self.pass_ = Pass("cell_keys", defines, ["v_pair"])

    def run(self, position: GpuArray, pairs: GpuArray, n: int) -> None:
        self.pass_.run(pairs.n, pairs, {"u_position": position}, u_count=n)


class CellKeysCompute:
    """Stage 1 as a compute kernel (the compute backend), same shader file."""

    def __init__(self, defines: dict[str, object]) -> None:
        self.kernel = Kernel("cell_keys", defines)

    def run(self, position: GpuArray, pairs: GpuArray, n: int) -> None:
        self.kernel.run(pairs.n, {0: position, 1: pairs}, u_count=n, u_size=pairs.n)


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


class ReorderCompute:
    """The reorder as a compute kernel (the compute backend); textures are kept in step for
    the vertex-shader passes that may read the particles next (step control, surface)."""

    def __init__(self) -> None:
        self.kernel = Kernel("reorder")

    def run(self, pairs: GpuArray, position: PingPong, velocity: PingPong, ids: PingPong,
            n: int) -> None:
        self.kernel.run(n, {0: pairs, 1: position.front, 2: velocity.front, 3: ids.front,
                            4: position.back, 5: velocity.back, 6: ids.back})
        for array in (position, velocity, ids):
            array.swap()
            array.front.sync()


def gpu_sort(keys: np.ndarray, method: str = "bitonic", backend: str = "vertex",
             **options: float) -> tuple[np.ndarray, np.ndarray]:
    """Sort keys on the GPU alone (for tests and benchmarks): sorted keys and permutation.

    The counting sort's key range is taken as 0 .. max(keys)."""
    keys = np.asarray(keys)
    if keys.ndim != 1 or keys.size == 0:
        raise ValueError("keys must be a non-empty 1-D array")
    if keys.min() < 0 or keys.max() >= int(PAD_KEY):
        raise ValueError("keys must lie in [0, 2^32 - 1)")
    pairs = pairs_for(keys)
    buffers = PingPong.like(len(pairs), 2, "u4")
    try:
        buffers.front.upload(pairs)
        make_sort(method, int(keys.max()) + 1, backend, **options).sort(buffers, len(keys))
        out = buffers.front.read()[: len(keys)]
    finally:
        buffers.release()
    return out[:, 0].astype(np.int64), out[:, 1].astype(np.int64)
