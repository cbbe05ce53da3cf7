"""Exclusive prefix sum on the GPU (compute shaders), the primitive behind the counting sort,
the incremental sort's compaction and the compacted marching cubes.

Scanning n + 1 values whose last is 0 leaves the total in element n: a count the next passes
read on the GPU (an offset, a dispatch size) without a read-back.
"""

from __future__ import annotations

import moderngl
import numpy as np

from fluidbench.gl import LOCAL_SIZE, Kernel, context

PER_THREAD = 16
BLOCK = PER_THREAD * LOCAL_SIZE  # values one work group scans


class ExclusiveScan:
    """Scans up to ``capacity`` uints in place; the block sums of every level are kept."""

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self.block = Kernel("scan", {"PER_THREAD": PER_THREAD})
        self.add = Kernel("scan", {"PER_THREAD": PER_THREAD, "SCAN_ADD": 1})
        self.sums: list[moderngl.Buffer] = []
        n = capacity
        while True:
            blocks = -(-n // BLOCK)
            self.sums.append(context().buffer(reserve=max(blocks, 1) * 4))
            if blocks <= 1:
                break
            n = blocks

    def dispatches(self, n: int) -> int:
        """Kernel dispatches a scan of n values takes."""
        blocks = -(-n // BLOCK)
        return 1 if blocks <= 1 else 2 + self.dispatches(blocks)

    def run(self, data: moderngl.Buffer, n: int) -> None:
        if n > self.capacity:
            raise ValueError(f"scan of {n} values exceeds its capacity {self.capacity}")
        self._level(data, n, 0)

    def _level(self, data: moderngl.Buffer, n: int, level: int) -> None:
        blocks = -(-n // BLOCK)
        sums = self.sums[level]
        self.block.run(n, {"data": data, "block_sum": sums}, groups=blocks)
        if blocks > 1:
            self._level(sums, blocks, level + 1)
            self.add.run(n, {"data": data, "block_sum": sums}, groups=blocks)

    def release(self) -> None:
        for buf in self.sums:
            buf.release()


def gpu_exclusive_scan(values: np.ndarray) -> np.ndarray:
    """Scan on the GPU alone (for tests): ``np.cumsum`` shifted right by one, as uint32."""
    values = np.ascontiguousarray(values, dtype=np.uint32)
    if values.size == 0:
        raise ValueError("nothing to scan")
    buf = context().buffer(values.tobytes())
    scan = ExclusiveScan(values.size)
    try:
        scan.run(buf, values.size)
        return np.frombuffer(buf.read(size=values.size * 4), dtype=np.uint32).copy()
    finally:
        scan.release()
        buf.release()
