"""A job source for the web runner's tests: a few hand-made jobs and records in the format of
fluidbench/web/record.py (the real source records the native pipeline)."""

from __future__ import annotations

import base64
import copy
import sys
from pathlib import Path
from typing import Any

import numpy as np

from fluidbench.errors import DeviceError
from fluidbench.web.record import FORMAT

TEX_WIDTH = 2048
N = 5000  # three texture rows: texel (i % 2048, i / 2048)
PAIRS_N, PAIRS_USED, PAIRS_KEYS = 3000, 2900, 64

#: The doubling pass's input: signs, the smallest normal, large and small magnitudes, each of
#: which doubles exactly in float32.
VALUES = np.concatenate([
    np.array([0.0, -0.0, 1.0, -1.5, 3.0e38 / 4, 2.5e-37, 1.17549435e-38, 0.1],
             dtype=np.float32),
    np.random.default_rng(7).standard_normal(N - 8).astype(np.float32) * 1000,
]).astype(np.float32)

DOUBLE = """#version 300 es
precision highp float;
precision highp int;
uniform highp sampler2D u_in;
uniform int u_width;
uniform float u_scale;
out float v_out;
void main() {
  int i = gl_VertexID;
  v_out = u_scale * texelFetch(u_in, ivec2(i % u_width, i / u_width), 0).x;
}
"""

COPY_PAIRS = """#version 300 es
precision highp float;
precision highp int;
uniform highp usampler2D u_pairs;
flat out uvec2 v_pair;
void main() {
  int i = gl_VertexID;
  v_pair = texelFetch(u_pairs, ivec2(i % 2048, i / 2048), 0).xy;
}
"""

TRIANGLE_VERTEX = """#version 300 es
precision highp float;
uniform mat4 u_transform;
void main() {
  vec2 corner = vec2(float(gl_VertexID % 2) * 1.6 - 0.8, float(gl_VertexID / 2) * 1.6 - 0.8);
  gl_Position = u_transform * vec4(corner, 0.0, 1.0);
}
"""

TRIANGLE_FRAGMENT = """#version 300 es
precision highp float;
uniform vec3 u_colour;
out vec4 colour;
void main() { colour = vec4(u_colour, 1.0); }
"""

IDENTITY = [1.0, 0, 0, 0, 0, 1.0, 0, 0, 0, 0, 1.0, 0, 0, 0, 0, 1.0]
BACKGROUND = [0.05, 0.08, 0.12, 1.0]
ORANGE = [1.0, 0.55, 0.1]
BLUE = [0.2, 0.5, 1.0]


def b64(values: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(values).tobytes()).decode()


def array(n: int, components: int, dtype: str, label: str) -> dict[str, Any]:
    rows = max(1, -(-n // TEX_WIDTH))
    return {"n": n, "components": components, "dtype": dtype,
            "width": TEX_WIDTH if rows > 1 else max(1, n), "height": rows, "label": label}


def double_record(repetitions: int) -> dict[str, Any]:
    """Random pairs copied (an integer pass), then the input doubled (a float pass), as the
    sort stage; each pass followed by the sync of what it wrote."""
    repetition = [
        {"op": "random_pairs", "array": 2, "n": PAIRS_USED, "keys": PAIRS_KEYS},
        {"op": "stage", "name": "sort"},
        {"op": "pass", "program": 1, "count": PAIRS_N, "inputs": {"u_pairs": {"array": 2}},
         "outputs": [3], "uniforms": {}},
        {"op": "sync", "array": 3},
        {"op": "pass", "program": 0, "count": N, "inputs": {"u_in": {"array": 0}},
         "outputs": [1], "uniforms": {"u_width": ["int", TEX_WIDTH], "u_scale": ["float", 2.0]}},
        {"op": "sync", "array": 1},
        {"op": "stage", "name": None},
    ]
    return {
        "format": FORMAT, "texWidth": TEX_WIDTH,
        "programs": [
            {"vertex": DOUBLE, "fragment": None, "varyings": ["v_out"], "capture": "separate"},
            {"vertex": COPY_PAIRS, "fragment": None, "varyings": ["v_pair"],
             "capture": "interleaved"},
        ],
        "arrays": [array(N, 1, "f4", "values"), array(N, 1, "f4", "doubled"),
                   array(PAIRS_N, 2, "u4", "pairs"), array(PAIRS_N, 2, "u4", "pairs.copy")],
        "textures": [], "frames": [],
        "setup": [{"op": "upload", "array": 0, "data": b64(VALUES)}],
        "repetitions": [copy.deepcopy(repetition) for _ in range(repetitions)],
        "results": {"doubled": 1, "pairs": 3},
    }


def triangle_record(repetitions: int, colour: list[float]) -> dict[str, Any]:
    """A frame cleared, a triangle drawn into it and presented, as the render stage."""
    repetition = [
        {"op": "stage", "name": "render"},
        {"op": "clear", "frame": 0, "colour": BACKGROUND},
        {"op": "draw", "program": 0, "frame": 0, "mode": "TRIANGLES", "count": 3, "inputs": {},
         "uniforms": {"u_transform": ["mat4", IDENTITY], "u_colour": ["vec3", colour]}},
        {"op": "present", "frame": 0},
    ]
    return {
        "format": FORMAT, "texWidth": TEX_WIDTH,
        "programs": [{"vertex": TRIANGLE_VERTEX, "fragment": TRIANGLE_FRAGMENT, "varyings": [],
                      "capture": "interleaved"}],
        "arrays": [], "textures": [], "frames": [{"width": 320, "height": 240}],
        "setup": [],
        "repetitions": [copy.deepcopy(repetition) for _ in range(repetitions)],
        "results": {},
    }


def job(id: str, experiment: str, variant: str, stages: list[str], columns: dict[str, Any],
        warmup: int = 1, repeats: int = 2, frame: bool = False, available: bool = True,
        reason: str = "", tuned: bool = False) -> dict[str, Any]:
    point = " ".join([f"variant={variant}", *(f"{k}={v}" for k, v in columns.items())])
    return {"id": id, "experiment": experiment, "variant": variant, "point": point,
            "stages": stages, "frame": frame, "warmup": warmup, "repeats": repeats,
            "columns": columns, "available": available, "reason": reason, "tuned": tuned}


def tuned_jobs() -> list[dict[str, Any]]:
    """Two combinations of the page's own tuning, then a job recorded with the fastest."""
    return [
        {**job("tune.0", "tune", "one", ["sort"], {"N": N}, frame=True, repeats=3),
         "tune": "fake=one"},
        {**job("tune.1", "tune", "two", ["sort"], {"N": N}, frame=True, repeats=3),
         "tune": "fake=two"},
        job("best", "frame", "best", ["render"], {"N": 3, "S": 16}, frame=True, tuned=True),
    ]


def default_jobs() -> list[dict[str, Any]]:
    return [
        job("preview", "frame", "preview", ["render"], {"N": 3}, warmup=0, repeats=4),
        job("double", "sorting", "bitonic", ["sort"], {"N": N, "C": 0, "scene": "fake"}),
        job("compute", "sorting", "counting", ["sort"], {"N": N, "C": 0, "scene": "fake"},
            available=False, reason="not available in WebGL2: needs compute shaders"),
        job("triangle", "frame", "report", ["render"], {"N": 3, "S": 16, "triangles": 1},
            frame=True),
    ]


class FakeJobs:
    """``jobs(profile)`` and ``record(job_id)`` over hand-made jobs; ``records`` maps a job id
    to its record (default: the doubling pass, or the triangle for frame jobs)."""

    def __init__(self, jobs: list[dict[str, Any]] | None = None,
                 records: dict[str, Any] | None = None) -> None:
        self._jobs = jobs if jobs is not None else default_jobs()
        self._records = records or {}
        self.calls: list[tuple[str, ...]] = []

    def jobs(self, profile: str) -> list[dict[str, Any]]:
        self.calls.append(("jobs", profile))
        return copy.deepcopy(self._jobs)

    def record(self, job_id: str, choice: str | None = None) -> dict[str, Any]:
        self.calls.append(("record", job_id) if choice is None else ("record", job_id, choice))
        if job_id in self._records:
            value = self._records[job_id]
            if isinstance(value, Exception):
                raise value
            return copy.deepcopy(value)
        spec = next(j for j in self._jobs if j["id"] == job_id)
        total = spec["warmup"] + spec["repeats"]
        if spec["experiment"] == "frame":
            return triangle_record(total, BLUE if job_id == "preview" else ORANGE)
        return double_record(total)


def too_big() -> DeviceError:
    return DeviceError("4294967296 elements exceed the device's limit of 33554432 per array")


def broken() -> FakeJobs:
    """A source whose one record breaks the format: the page must stop, saying so."""
    record = double_record(3)
    record["repetitions"][1].append({"op": "frobnicate"})
    return FakeJobs([job("double", "sorting", "bitonic", ["sort"], {"N": N})],
                    {"double": record})


def serve_argv(fake: str, *args: str) -> list[str]:
    """The command line of ``fluidbench serve ARGS`` in a process of its own whose job source
    is this module's ``fake`` (a class or a function making one)."""
    wrapper = (f"import sys; sys.path.insert(0, {str(Path(__file__).parent)!r}); "
               f"import web_fakes, fluidbench.web.server as s; s.native_source = web_fakes.{fake}; "
               "from fluidbench.cli import main; raise SystemExit(main(sys.argv[1:]))")
    return [sys.executable, "-c", wrapper, "serve", *args]
