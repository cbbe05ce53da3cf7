"""What the GL device is, the limits the pipeline depends on, and whether the device would meet
the OpenGL ES 3.2 minimums the pipeline relies on (so the same shaders could run on a phone GPU
such as the report's Mali-T880)."""

from __future__ import annotations

import ctypes
import ctypes.util
from typing import Any

from fluidbench import gl

# Limits moderngl does not list in ctx.info, read with glGetIntegerv through libglvnd.
_RAW_LIMITS = {
    "GL_MAX_TRANSFORM_FEEDBACK_SEPARATE_ATTRIBS": 0x8C8B,
    "GL_MAX_TRANSFORM_FEEDBACK_INTERLEAVED_COMPONENTS": 0x8C8A,
    "GL_MAX_TRANSFORM_FEEDBACK_SEPARATE_COMPONENTS": 0x8C80,
    "GL_MAX_GEOMETRY_TOTAL_OUTPUT_COMPONENTS": 0x8DE1,
}

#: (limit, GLES 3.2 minimum, what the pipeline uses it for).  A device below a minimum could
#: not be a conformant GLES 3.2 device; the pipeline itself needs only what the note says.
ES32_MINIMUMS: list[tuple[str, int, str]] = [
    ("GL_MAX_TEXTURE_SIZE", 2048, "arrays are 2048-texel-wide textures"),
    ("GL_MAX_VERTEX_TEXTURE_IMAGE_UNITS", 16, "vertex passes read <= 6 textures"),
    ("GL_MAX_TRANSFORM_FEEDBACK_SEPARATE_ATTRIBS", 4, "passes capture <= 3 separate outputs"),
    ("GL_MAX_TRANSFORM_FEEDBACK_INTERLEAVED_COMPONENTS", 64, "one pass captures <= 24 floats"),
    ("GL_MAX_GEOMETRY_OUTPUT_VERTICES", 256, "marching cubes emits <= 15 vertices a cell"),
    ("GL_MAX_GEOMETRY_TOTAL_OUTPUT_COMPONENTS", 1024, "15 vertices x 10 components"),
    ("GL_MAX_COMPUTE_WORK_GROUP_INVOCATIONS", 128, "compute passes use 128-wide groups"),
    ("GL_MAX_SHADER_STORAGE_BLOCK_SIZE", 1 << 27, "compute-backend arrays"),
    ("GL_MAX_COMPUTE_SHADER_STORAGE_BLOCKS", 4, "compute passes bind <= 4 storage blocks"),
]


def _raw_limits() -> dict[str, int | None]:
    name = ctypes.util.find_library("OpenGL") or "libOpenGL.so.0"
    try:
        lib = ctypes.CDLL(name)
    except OSError:
        return dict.fromkeys(_RAW_LIMITS)
    out: dict[str, int | None] = {}
    value = ctypes.c_int(0)
    for key, enum in _RAW_LIMITS.items():
        value.value = -1
        lib.glGetIntegerv(enum, ctypes.byref(value))
        out[key] = value.value if value.value >= 0 else None
    return out


def device_report() -> dict[str, Any]:
    ctx = gl.context()
    info = dict(ctx.info)
    info.update(_raw_limits())
    checks = []
    for key, minimum, why in ES32_MINIMUMS:
        value = info.get(key)
        scalar = min(value) if isinstance(value, tuple) else value
        checks.append({"limit": key, "value": value, "es32_minimum": minimum,
                       "meets": scalar is not None and scalar >= minimum, "used_for": why})
    return {
        "backend": gl.backend_name(),
        "renderer": info["GL_RENDERER"],
        "vendor": info["GL_VENDOR"],
        "version": info["GL_VERSION"],
        "clock": gl.clock_kind(),
        "max_particles": gl.max_elements(ctx),
        "limits": {k: info.get(k) for k in (
            "GL_MAX_SHADER_STORAGE_BLOCK_SIZE", "GL_MAX_TEXTURE_SIZE",
            "GL_MAX_VERTEX_TEXTURE_IMAGE_UNITS", "GL_MAX_COMPUTE_WORK_GROUP_SIZE",
            "GL_MAX_COMPUTE_WORK_GROUP_COUNT", "GL_MAX_COMPUTE_WORK_GROUP_INVOCATIONS",
            *_RAW_LIMITS, "GL_MAX_GEOMETRY_OUTPUT_VERTICES", "GL_MAX_GEOMETRY_OUTPUT_COMPONENTS",
            "GL_MAX_VERTEX_SHADER_STORAGE_BLOCKS")},
        "es32_checks": checks,
        "meets_es32_minimums": all(c["meets"] for c in checks),
    }


def format_report(report: dict[str, Any]) -> str:
    lines = [
        f"renderer   {report['renderer']}",
        f"vendor     {report['vendor']}",
        f"version    {report['version']}",
        f"backend    {report['backend']}   timing clock: {report['clock']}",
        f"max N      {report['max_particles']} particles per array",
        "limits:",
    ]
    lines += [f"  {k:<52} {v}" for k, v in report["limits"].items()]
    lines.append("GLES 3.2 minimums the pipeline relies on:")
    for c in report["es32_checks"]:
        mark = "ok " if c["meets"] else "LOW"
        lines.append(f"  {mark} {c['limit']:<50} {c['value']!s:>12} >= {c['es32_minimum']:<10}"
                     f" ({c['used_for']})")
    verdict = "meets" if report["meets_es32_minimums"] else "does NOT meet"
    lines.append(f"this device {verdict} the GLES 3.2 minimums above")
    return "\n".join(lines)
