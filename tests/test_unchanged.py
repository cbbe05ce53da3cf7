"""Refactors change no bit: states, fields and meshes of the shipped scenes, in the report's
configuration and in the variants beyond it, hashed on a recorded commit and compared here.

A change that means to alter results (new physics, a new kernel) rewrites the hashes on
purpose: ``python tests/test_unchanged.py --write`` (and says so in its commit).  The hashes are
of llvmpipe's float32 results; another renderer gives other bits, so elsewhere the test is
skipped with the renderer named."""

import hashlib
import json
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

HASHES = Path(__file__).with_name("data") / "unchanged.json"
STEPS = 17  # past the first step check and walls narrowing (every 16 steps)

#: (scene, changes): the report's configuration of each shipped scene, and the variants
CASES = {
    "dam-break": ("dam-break", {"surface.every": 4}),
    "drop": ("drop", {"surface.every": 4}),
    "column": ("column", {}),
    "dam-break-best": ("dam-break", {"surface.every": 4, "backend": "compute",
                                     "grid.sort": "counting", "surface.method": "compact",
                                     "surface.bounds": "fluid"}),
    "drop-coherent": ("drop", {"surface.every": 4, "grid.sort": "incremental",
                               "surface.reuse": 0.001, "surface.normals": "differences"}),
    "column-compute": ("column", {"backend": "compute", "grid.sort": "incremental",
                                  "sph.walls": "all", "grid.keys": "morton"}),
}


def digest(array: np.ndarray) -> str:
    array = np.ascontiguousarray(array)
    return hashlib.sha256(array.dtype.str.encode() + str(array.shape).encode()
                          + array.tobytes()).hexdigest()[:24]


def run_case(scene_name: str, changes: dict) -> dict[str, str]:
    from fluidbench.pipeline import Simulation
    from fluidbench.scene import QueryCoverageWarning, Scene

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", QueryCoverageWarning)
        scene = Scene.load(scene_name).with_values(changes) if changes else Scene.load(
            scene_name)
    with Simulation(scene) as sim:
        sim.step(STEPS)
        out = {f"state.{k}": digest(v) for k, v in sim.state().items()}
        if sim.surface is not None:
            sim.prepare()
            out["field"] = digest(sim.field())
            mesh = sim.mesh()
            out["mesh.vertices"] = digest(mesh.vertices)
            out["mesh.normals"] = digest(mesh.normals)
            out["mesh.triangles"] = digest(mesh.triangle_set())
    return out


def renderer() -> str:
    from fluidbench import gl

    return gl.renderer()


@pytest.mark.parametrize("case", sorted(CASES))
def test_results_are_bit_for_bit_unchanged(ctx, case):
    recorded = json.loads(HASHES.read_text())
    if recorded["renderer"] != renderer():
        pytest.skip(f"hashes recorded on {recorded['renderer']}, this is {renderer()}")
    assert run_case(*CASES[case]) == recorded["cases"][case]


if __name__ == "__main__" and "--write" in sys.argv:
    from fluidbench.bench.results import commit

    HASHES.parent.mkdir(exist_ok=True)
    HASHES.write_text(json.dumps({"renderer": renderer(), "commit": commit(),
                                  "steps": STEPS,
                                  "cases": {c: run_case(*CASES[c]) for c in sorted(CASES)}},
                                 indent=1) + "\n")
    print(f"wrote {HASHES}")
