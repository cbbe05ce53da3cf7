"""The ``peers`` experiment's workloads: one family per work (grid, step, mesh), whose variants
are the tools of that work, each run in its own subprocess (:mod:`fluidbench.bench.peers`).

A tool that cannot run (package missing, no CUDA device, its process crashed) still writes its
rows, with an empty ``ms`` and the reason in ``note``, so the report can say why it is absent.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

from fluidbench.bench import results, workloads
from fluidbench.bench.peers import TOOLS, PeerProcess, PeerUnavailable, start, tools_for
from fluidbench.bench.peers.work import WORKS
from fluidbench.limits import MAX_SAMPLES

SIZE = {"grid": "N", "step": "N", "mesh": "S"}
RUN_TIMEOUT_S = 300.0


def family_name(work: str) -> str:
    return f"peers_{work}"


# --------------------------------------------------------------------------- workload


class PeerWorkload:
    """A harness workload whose repetitions run in the tool's own subprocess.

    When the tool cannot run, or its process dies part-way, the remaining repetitions time
    nothing (``nan``) and :meth:`info` carries the reason as ``note``: a skipped tool is a
    recorded fact, never a failed sweep.
    """

    def __init__(self, tool: str, params: Mapping[str, Any], timeout: float = RUN_TIMEOUT_S,
                 entry: str | None = None) -> None:
        self.tool = TOOLS[tool]
        self.params = dict(params)
        self.stage = self.tool.work  # each work times one stage of its own name
        self.note = ""
        self.last_info: dict[str, Any] = {}
        self.peer: PeerProcess | None = None
        try:
            self.peer = start(tool, self.params, timeout=timeout, entry=entry)
        except PeerUnavailable as exc:
            self.note = str(exc)

    def _lost(self, exc: PeerUnavailable) -> None:
        self.note = str(exc)
        if self.peer is not None:
            self.peer.close()
        self.peer = None

    def setup(self) -> None:
        if self.peer is not None:
            try:
                self.peer.setup()
            except PeerUnavailable as exc:
                self._lost(exc)

    def run(self) -> dict[str, float]:
        if self.peer is not None:
            try:
                return self.peer.run()
            except PeerUnavailable as exc:
                self._lost(exc)
        return {self.stage: math.nan}

    def latest_info(self, read: Callable[[Mapping[str, Any]], dict[str, Any]] = dict
                    ) -> dict[str, Any]:
        """The peer's last info, as ``read`` turns it into columns (empty if it never ran)."""
        if self.peer is not None:
            try:
                self.last_info = read(self.peer.info())
            except PeerUnavailable as exc:
                self._lost(exc)
        return dict(self.last_info)

    def row(self, info: Mapping[str, Any]) -> dict[str, Any]:
        """``info`` with the note of why the tool did not run, cut to the CSV's columns."""
        info = {**info, **({"note": self.note} if self.note else {})}
        return {k: v for k, v in info.items() if k in results.COLUMNS}

    def info(self) -> dict[str, Any]:
        return self.row(self.latest_info(schema_info) or {
            **self.params, "renderer": f"{self.tool.label} (not run)", "clock": "wall"})

    def close(self) -> None:
        if self.peer is not None:
            self.peer.close()


def schema_info(info: Mapping[str, Any]) -> dict[str, Any]:
    """A peer's info as CSV columns; what has no column of its own joins ``config``."""
    known = {k: v for k, v in info.items() if k in results.COLUMNS}
    rest = [f"{k}={v}" for k, v in info.items() if k not in results.COLUMNS]
    if rest:
        known["config"] = " ".join(filter(None, [str(known.get("config", "")), *rest]))
    return known


def families() -> list[workloads.Family]:
    """One family per work (``peers_grid``, ``peers_step``, ``peers_mesh``), its variants the
    tools of that work (:data:`fluidbench.bench.peers.TOOLS`)."""
    sizes = {"N": workloads.Param("N", int, "number of particles (grid points, or the dam-break "
                                           "scaled to about N)", 2, 1 << 26),
             "S": workloads.Param("S", int, "field samples per axis (S^3 samples)", 2,
                                   MAX_SAMPLES)}
    helps = {"grid": "neighbour grid build: fluidbench's sorts against NumPy and scipy",
             "step": "one SPH step of the dam-break: fluidbench against SPlisHSPlasH and Taichi",
             "mesh": "marching cubes of one field: fluidbench against scikit-image, VTK, "
                     "PyMCubes"}
    out = []
    for work in WORKS:
        size = SIZE[work]
        power = 3 if size == "S" else 1
        tools = tools_for(work)
        out.append(workloads.Family(
            family_name(work), helps[work], {size: sizes[size]}, (work,),
            lambda p, size=size, power=power: float(p[size]) ** power, tools[0].name,
            {tool.name: (lambda params, name=tool.name: PeerWorkload(name, params))
             for tool in tools}))
    return out
