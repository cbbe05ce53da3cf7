"""Stages 1-2: cell key per particle, then sort of (cell key, slot) pairs (report section 2.1).

The report sorts with a bitonic network: O(log^2 P) passes over P = next power of two >= N,
one vertex-shader invocation per element per pass.  After the sort a reorder pass gathers the
particles into sorted order so that each cell's particles are contiguous.

Every sort is a :class:`~fluidbench.stages.Stage` on ``state.pairs`` (padded to a power of two;
the result in ``pairs.front``); one whose counts are the cell-start index
(``writes_cell_start``) fills ``state.cell_start`` too, and the index stage then only copies
it into its texture.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import moderngl
import numpy as np

from fluidbench import gl
from fluidbench.gl import (
    LOCAL_SIZE,
    GpuArray,
    Kernel,
    Pass,
    PingPong,
    Plan,
    Struct,
    context,
)
from fluidbench.gl import Field as Word
from fluidbench.grid import GridSpec
from fluidbench.scan import ExclusiveScan
from fluidbench.stages import State

if TYPE_CHECKING:
    from fluidbench.scene import Scene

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


def n_keys(scene: Scene) -> int:
    """The size of the scene's key space (what a counting sort counts into)."""
    return GridSpec.of(scene).n_keys


class BitonicSort:
    """The report's sort: the full bitonic network every step, whatever the input order.

    ``fuse`` consecutive steps of a merge stage run in one pass (see bitonic_step.glsl); the
    network is unchanged, there are just fewer transform-feedback round trips.
    """

    writes_cell_start = False

    def __init__(self, scene: Scene | None = None, defines: object = None, fuse: int = 2) -> None:
        if fuse not in (1, 2):
            raise ValueError("fuse must be 1 or 2 steps per pass")
        self.steps = {levels: Pass("bitonic_step", {"LEVELS": levels})
                      for levels in range(1, fuse + 1)}
        self.fuse = fuse
        self.passes = 0

    def run(self, state: State) -> None:
        self.passes = self.sort(state.pairs, next_pow2(state.n))

    def sort(self, pairs: PingPong, size: int) -> int:
        """Sort the first ``size`` (a power of two) pairs of ``pairs.front``, swapping after
        every pass (the result in ``front``); returns the passes."""
        passes, stage = 0, 1
        while (1 << stage) <= size:
            step = stage - 1  # log2 of the compare distance, from k/2 down to 1
            while step >= 0:
                levels = min(self.fuse, step + 1)
                shift = step - levels + 1
                self.steps[levels].run(size, {"u_pairs": pairs.front, "pair": pairs.back},
                                       u_k=1 << stage, u_shift=shift)
                pairs.swap()
                passes += 1
                step -= levels
            stage += 1
        return passes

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

    def run(self, pairs: GpuArray | moderngl.Buffer, size: int) -> int:
        """Sort the first ``size`` pairs; returns the number of dispatches."""
        passes = self.schedule(size)
        for kernel, k, j in passes:
            if kernel == "step":
                self.kernels[kernel].run(size // 2, {"pairs": pairs}, u_k=k, u_j=j)
            else:
                self.kernels[kernel].run(size, {"pairs": pairs}, groups=size // self.block,
                                         u_k=k)
        return len(passes)

    def run_indirect(self, pairs: moderngl.Buffer, plan: Plan, field: str) -> None:
        """The passes of a sort of ``capacity`` pairs, each dispatch's work-group count read
        from ``plan``'s ``field`` (one dispatch a pass): a count of zero skips a pass."""
        for p, (kernel, k, j) in enumerate(self.schedule(self.capacity)):
            self.kernels[kernel].run_indirect(plan, field, {"pairs": pairs}, index=p,
                                              u_k=k, u_j=j, u_count=self.capacity // 2)


class BitonicSortCompute:
    """The report's network (``bitonic``) as compute kernels: the compute backend's sort."""

    writes_cell_start = False

    def __init__(self, scene: Scene | None = None, defines: object = None) -> None:
        self.network: BitonicNetwork | None = None
        self.passes = 0

    def run(self, state: State) -> None:
        pairs = state.pairs
        size = next_pow2(state.n)
        if self.network is None or self.network.capacity != size:
            self.network = BitonicNetwork(size)
        self.passes = self.network.run(pairs.front, size)
        pairs.front.sync()

    def release(self) -> None:
        """The network's kernels hold no buffers."""


class CountingSort:
    """Counting sort (atomic count per cell, exclusive scan, scatter, stable re-rank): the
    binning of current GPU fluid codes.  Its scan is the cell-start index, so it writes
    ``state.cell_start`` (``writes_cell_start``) and the index pass is not needed."""

    writes_cell_start = True

    def __init__(self, scene: Scene | None = None, defines: object = None,
                 keys: int | None = None) -> None:
        """``keys``: the key space, 0 .. keys - 1 (the scene's, when a scene is given)."""
        self.n_keys = n_keys(scene) if scene is not None else int(keys or 0)
        if self.n_keys < 1:
            raise ValueError("the counting sort needs the number of keys (keys >= 1)")
        self.fill = Kernel("fill")
        self.count = Kernel("counting_sort", {"COUNT": 1})
        self.scatter = Kernel("counting_sort", {"SCATTER": 1})
        self.stabilise = Kernel("counting_sort", {"STABILISE": 1})
        self.scan = ExclusiveScan(self.n_keys + 1)
        self.rank: moderngl.Buffer | None = None
        self.passes = 0

    def run(self, state: State) -> None:
        pairs, n, start = state.pairs, state.n, state.cell_start
        if start is None or start.n != self.n_keys + 1:
            raise ValueError(f"the counting sort writes a cell_start of {self.n_keys + 1} "
                             "entries")
        if self.rank is None or self.rank.size < n * 4:
            if self.rank is not None:
                self.rank.release()
            self.rank = context().buffer(reserve=n * 4)
        self.fill.run(self.n_keys + 1, {"data": start}, u_value=0)
        counted = {"pairs": pairs.front, "cell_start": start, "rank": self.rank}
        self.count.run(n, counted)
        self.scan.run(start.buffer, self.n_keys + 1)
        self.scatter.run(n, {**counted, "sorted": pairs.back})
        # the padding above n is already in place in front, which receives the final order
        self.stabilise.run(n, {"pairs": pairs.back, "cell_start": start,
                               "sorted": pairs.front})
        self.passes = 5 + self.scan.dispatches(self.n_keys + 1)
        pairs.front.sync()

    def release(self) -> None:
        self.scan.release()
        if self.rank is not None:
            self.rank.release()
            self.rank = None


def incremental_plan(passes: int) -> Struct:
    """The incremental sort's plan: the moved pairs, whether all are sorted again, how many
    are sorted and over how large a network, then a dispatch per network pass."""
    return Struct("PLAN", Word("moved"), Word("full"), Word("sorted"), Word("size"),
                  Word("passes", 3, count=max(1, passes)))


class IncrementalSort:
    """The report's proposed incremental sort, exact (see incremental_sort.glsl): only the
    pairs whose key changed since the last sort are sorted, then merged with the rest; when
    more than ``limit`` (a fraction of N) moved, it sorts all pairs with the same network.

    The repair is sized on the GPU (indirect dispatch), so nothing is read back in a step;
    ``moved``, ``fell_back`` and ``passes`` read the plan back and are for after the step.
    """

    writes_cell_start = False

    def __init__(self, scene: Scene | None = None, defines: object = None,
                 limit: float = 0.25) -> None:
        if not 0.0 <= limit <= 1.0:
            raise ValueError(f"limit must lie in [0, 1], got {limit}")
        self.limit = limit
        self.n = self.size = 0
        self.owned: list[moderngl.Buffer | Plan] = []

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
        self.plan = Plan(incremental_plan(self.n_passes))
        self.kernels = {stage: Kernel("incremental_sort", {stage: 1, **self.plan.struct.defines()})
                        for stage in ("MARK", "PLAN", "SPLIT", "MERGE")}
        # no previous order yet: every key counts as moved, so the first sort is the full one
        self.previous_key = ctx.buffer(np.full(n, PAD_KEY, dtype=np.uint32).tobytes())
        self.flags = ctx.buffer(reserve=(n + 1) * 4)
        self.moved_pairs = ctx.buffer(reserve=size * 8)
        self.kept_pairs = ctx.buffer(reserve=n * 8)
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

    def run(self, state: State) -> None:
        pairs, n = state.pairs, state.n
        if n != self.n:
            self._allocate(n)
        arrays = {"pairs": pairs.front, "previous_key": self.previous_key, "flags": self.flags,
                  "moved": self.moved_pairs, "kept": self.kept_pairs, "sorted": pairs.back,
                  "plan": self.plan.buffer, "schedule": self.schedule}
        uniforms = {"u_n": n, "u_limit": int(self.limit * n), "u_block": self.network.block,
                    "u_passes": self.n_passes}
        k = self.kernels
        k["MARK"].run(n, arrays, **uniforms)
        self.scan.run(self.flags, n + 1)
        k["PLAN"].run(1, arrays, **uniforms)
        k["SPLIT"].run(self.size, arrays, **uniforms)
        self.network.run_indirect(self.moved_pairs, self.plan, "passes")
        k["MERGE"].run(self.size, arrays, **uniforms)
        pairs.swap()
        pairs.front.sync()

    @property
    def moved(self) -> int:
        """Pairs whose key changed in the last sort (a read-back: call after the step)."""
        return int(self.plan.read()["moved"])

    @property
    def fell_back(self) -> bool:
        return bool(self.plan.read()["full"])

    @property
    def passes(self) -> int:
        """Dispatches that did work in the last sort (a read-back: call after the step)."""
        if not self.size:
            return 0
        groups = np.atleast_2d(self.plan.read()["passes"])[: self.n_passes, 0]
        return 4 + self.scan.dispatches(self.n + 1) + int(np.count_nonzero(groups))


def incremental_bounds(n: int, limit: int) -> list[int]:
    """The cases of the vertex-pass incremental sort, by the most moved pairs each takes: 0,
    then powers of two up to ``limit`` (the network over the next power of two at least the
    moved count), ``limit`` itself, and above it n (the fallback: every pair sorted)."""
    bounds = [0]
    while bounds[-1] < limit:
        bounds.append(min(limit, max(1, 2 * bounds[-1])))
    if n > limit:
        bounds.append(n)
    return bounds


class IncrementalSortVertex:
    """The report's proposed incremental sort in vertex passes (WebGL2's form; the compute
    backend's is :class:`IncrementalSort`), exact: the pairs whose key changed since the last
    sort are found (a mark pass, then a prefix sum by doubling), gathered (a binary search
    each) and sorted by the report's bitonic network over the next power of two at least
    their count, then merged with the pairs that did not move (the merge path); when more
    than ``limit`` (a fraction of N) moved, every pair is sorted by the same network.

    GLES 3.0 cannot size a pass on the GPU (no indirect draws), so the host reads back the
    moved count once a sort (:func:`fluidbench.gl.choose`, which a record replays) and issues
    the network that count needs: the cost follows the particles that moved.
    """

    writes_cell_start = False

    def __init__(self, scene: Scene | None = None, defines: object = None,
                 limit: float = 0.25, fuse: int = 2) -> None:
        if not 0.0 <= limit <= 1.0:
            raise ValueError(f"limit must lie in [0, 1], got {limit}")
        self.limit = limit
        self.network = BitonicSort(fuse=fuse)
        self.mark = Pass("incremental_mark")
        self.scan_step = Pass("prefix_sum")
        self.gather = {part: Pass("incremental_gather", {part: 1}) for part in ("MOVED", "KEPT")}
        self.merge = Pass("incremental_merge")
        self.n = self.size = 0
        self.moved = self.passes = 0
        self.fell_back = False
        self.owned: list[GpuArray | PingPong] = []

    def _allocate(self, n: int) -> None:
        self.release()
        size = next_pow2(n)
        self.n, self.size = n, size
        self.max_moved = int(self.limit * n)
        self.bounds = incremental_bounds(n, self.max_moved)
        # no previous order yet: every key counts as moved, so the first sort is the full one
        self.previous_key = GpuArray(size, 1, "u4")
        self.previous_key.upload(np.full(size, PAD_KEY, dtype=np.uint32))
        self.scan = PingPong.like(n, 1, "u4")
        self.moved_pairs = PingPong.like(size, 2, "u4")
        self.kept_pairs = GpuArray(n, 2, "u4")
        self.owned = [self.previous_key, self.scan, self.moved_pairs, self.kept_pairs]

    def release(self) -> None:
        for array in self.owned:
            array.release()
        self.owned = []
        self.n = self.size = 0

    def run(self, state: State) -> None:
        pairs, n = state.pairs, state.n
        if n != self.n:
            self._allocate(n)
        self.mark.run(n, {"u_pairs": pairs.front, "u_previous_key": self.previous_key,
                          "flag": self.scan.front})
        self.passes = 1
        step = 1
        while step < n:
            self.scan_step.run(n, {"u_values": self.scan.front, "sum": self.scan.back},
                               u_step=step)
            self.scan.swap()
            self.passes += 1
            step <<= 1
        self.moved = gl.choose(self.scan.front, n - 1, self.bounds, self._repair(state))
        self.fell_back = self.moved > self.max_moved
        bound = next(b for b in self.bounds if self.moved <= b)
        size = self._network_size(bound)
        self.passes += ((1 + bitonic_passes(size, self.network.fuse)) if size else 0) \
            + (0 if self.fell_back else 1) + 1
        pairs.swap()

    def _network_size(self, bound: int) -> int:
        """The network's size for at most ``bound`` moved pairs (0: none to sort)."""
        if bound > self.max_moved:
            return self.size
        return next_pow2(bound) if bound else 0

    def _repair(self, state: State) -> Callable[[int], None]:
        """Case k of the repair: the sort of at most ``bounds[k]`` moved pairs into
        ``pairs.back`` (the fallback's, for the last case above the limit)."""
        pairs, n = state.pairs, state.n
        uniforms = {"u_n": n, "u_limit": self.max_moved}

        def case(k: int) -> None:
            size = self._network_size(self.bounds[k])
            inputs = {"u_pairs": pairs.front, "u_scan": self.scan.front}
            # a PingPong of its own: a case the host did not take leaves the host's unchanged
            moved = PingPong(self.moved_pairs.front, self.moved_pairs.back)
            if size:
                self.gather["MOVED"].run(size, {**inputs, "pair": moved.front}, **uniforms)
                self.network.sort(moved, size)
            if self.bounds[k] <= self.max_moved:
                self.gather["KEPT"].run(n, {**inputs, "pair": self.kept_pairs}, **uniforms)
            self.merge.run(self.size, {**inputs, "u_kept": self.kept_pairs,
                                       "u_moved": moved.front, "pair": pairs.back,
                                       "previous_key": self.previous_key}, **uniforms)
        return case

class CellKeys:
    """Stage 1 (calcHash): pairs[i] = (cell key of particle in slot i, i), padded; a vertex
    pass, or with ``kernel`` its compute twin (the compute backend), same shader file."""

    kernel = False

    def __init__(self, scene: Scene | None, defines: dict[str, object]) -> None:
        self.program = Kernel("cell_keys", defines) if self.kernel else Pass("cell_keys", defines)

    def run(self, state: State) -> None:
        pairs = state.pairs.front
        self.program.run(pairs.n, {"u_position": state.position.front, "pair": pairs},
                         u_count=state.n, u_size=pairs.n)

    def release(self) -> None:
        """A pass holds no buffers."""


class CellKeysCompute(CellKeys):
    kernel = True


class Reorder:
    """Gather position, velocity and id into the order of the sorted pairs, and every array
    another stage carries per particle (``state.carried``) with them.  The compute twin
    keeps the textures in step for the vertex-shader passes that may read the particles next
    (step control, surface)."""

    kernel = False

    def __init__(self, scene: Scene | None = None, defines: object = None) -> None:
        self.program = Kernel("reorder") if self.kernel else Pass("reorder")
        self.gather = Kernel("gather") if self.kernel else Pass("gather")

    def run(self, state: State) -> None:
        position, velocity, ids = state.position, state.velocity, state.ids
        self.program.run(state.n, {"u_pairs": state.pairs.front, "u_position": position.front,
                                   "u_velocity": velocity.front, "u_ids": ids.front,
                                   "position": position.back, "velocity": velocity.back,
                                   "id": ids.back})
        for carried in state.carried:
            self.gather.run(state.n, {"u_pairs": state.pairs.front, "u_array": carried.front,
                                      "array": carried.back})
        for array in (position, velocity, ids, *state.carried):
            array.swap()
            if self.kernel:
                array.front.sync()

    def release(self) -> None:
        """A pass holds no buffers."""


class ReorderCompute(Reorder):
    kernel = True


def gpu_sort(keys: np.ndarray, sort: type = BitonicSort,
             **options: float) -> tuple[np.ndarray, np.ndarray]:
    """Sort keys on the GPU alone with the stage class ``sort`` (for tests and benchmarks):
    sorted keys and permutation.  A counting sort counts into 0 .. max(keys)."""
    keys = np.asarray(keys)
    if keys.ndim != 1 or keys.size == 0:
        raise ValueError("keys must be a non-empty 1-D array")
    if keys.min() < 0 or keys.max() >= int(PAD_KEY):
        raise ValueError("keys must lie in [0, 2^32 - 1)")
    pairs = pairs_for(keys)
    counting = sort is CountingSort
    state = State(n=len(keys), pairs=PingPong.like(len(pairs), 2, "u4"),
                  cell_start=GpuArray(int(keys.max()) + 2, 1, "i4") if counting else None)
    sorter = sort(keys=int(keys.max()) + 1, **options) if counting else sort(**options)
    try:
        state.pairs.front.upload(pairs)
        sorter.run(state)
        out = state.pairs.front.read()[: len(keys)]
    finally:
        sorter.release()
        state.release()
    return out[:, 0].astype(np.int64), out[:, 1].astype(np.int64)
