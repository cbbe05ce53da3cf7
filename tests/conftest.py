import contextlib
import os
import secrets
import subprocess
import sys

import numpy as np
import pytest

from fluidbench import kernels
from fluidbench.pipeline import Simulation
from fluidbench.registry import MESH_METHODS, sort_class
from fluidbench.scene import Scene
from fluidbench.stages import State
from fluidbench.stages.density import density_reference, neighbour_pairs
from fluidbench.stages.field import SampleGrid, from_volume
from fluidbench.stages.force import step_reference
from fluidbench.stages.mesh import gpu_marching_cubes as gpu_form
from fluidbench.stages.sort import gpu_sort

os.environ.setdefault("FLUIDBENCH_GL_BACKEND", "egl")


@pytest.fixture(scope="session")
def ctx():
    from fluidbench import gl

    return gl.context()


@pytest.fixture(autouse=True)
def _own_cache(tmp_path_factory, monkeypatch):
    """No test reads or writes the user's cache (a tuning of this machine's ``best``)."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path_factory.mktemp("cache")))


@pytest.fixture
def rng(request):
    """Fresh random inputs every run; the seed is in the test report, to replay a failure
    with FLUIDBENCH_SEED=<seed>."""
    seed = int(os.environ.get("FLUIDBENCH_SEED", secrets.randbits(32)))
    request.node.user_properties.append(("seed", seed))
    print(f"FLUIDBENCH_SEED={seed}")
    return np.random.default_rng(seed)


def scene_dict(**overrides):
    """A small valid scene as a dict; overrides are dotted keys."""
    raw = {
        "name": "test",
        "domain": {"min": [0.0, 0.0, 0.0], "max": [1.0, 1.0, 1.0]},
        "sph": {"smoothing_length": 0.1, "rest_density": 1000.0, "speed_of_sound": 20.0,
                "viscosity": 0.05, "gravity": [0.0, -9.81, 0.0], "dt": 2e-4},
        "grid": {"cells": 10, "query": "cell27"},
        "fluid": [{"min": [0.2, 0.0, 0.2], "max": [0.6, 0.4, 0.6], "spacing": 0.05}],
    }
    for dotted, value in overrides.items():
        *tables, key = dotted.split(".")
        node = raw
        for t in tables:
            node = node.setdefault(t, {})
        if value is None:
            node.pop(key, None)
        else:
            node[key] = value
    return raw


def particles_scene(points, velocities=None, spacing=0.05, **overrides):
    """A scene of the given particles (a [[particles]] table) in scene_dict's box."""
    raw = scene_dict(**{"fluid": None, **overrides})
    table = {"position": np.asarray(points).tolist(), "spacing": spacing}
    if velocities is not None:
        table["velocity"] = np.asarray(velocities).tolist()
    raw["particles"] = [table]
    return Scene.from_dict(raw)


def write_toml(path, raw):
    """``raw`` (tables, arrays of tables, numbers, strings, booleans, lists) as a TOML file."""
    lines = []

    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, list | tuple):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + " }"
        return repr(float(v)) if isinstance(v, float) else str(v)

    def tables(v):
        return isinstance(v, list) and v and all(isinstance(x, dict) for x in v)

    def emit(table, prefix):
        for key, v in table.items():
            if not isinstance(v, dict) and not tables(v):
                lines.append(f"{key} = {value(v)}")
        for key, v in table.items():
            name = f"{prefix}.{key}" if prefix else key
            if isinstance(v, dict):
                lines.append(f"[{name}]")
                emit(v, name)
            elif tables(v):
                for item in v:
                    lines.append(f"[[{name}]]")
                    emit(item, name)

    emit(raw, "")
    path.write_text("\n".join(lines) + "\n")
    return path


def sort_keys(keys, method="bitonic", backend="vertex", **options):
    """Sort keys on the GPU with the sort a scene names ``method`` on ``backend``."""
    return gpu_sort(keys, sort_class(method, backend), **options)


def sort_state(pairs, n, cell_start=None):
    """The state a sort runs on: the (key, slot) pairs of n particles (and an index)."""
    return State(n=n, pairs=pairs, cell_start=cell_start)



# --------------------------------------------------------------------------- shared checks


def random_scene(rng, n, query, h, cells, **extra):
    """n particles scattered over the unit cube with random velocities."""
    pts = rng.uniform(0.0, 1.0, size=(n, 3))
    raw = scene_dict(**{"grid.query": query, "grid.cells": cells, "sph.smoothing_length": h,
                        "fluid": None, **extra})
    raw["particles"] = [{"position": pts.tolist(), "spacing": 0.04,
                         "velocity": rng.normal(0.0, 0.5, size=(n, 3)).tolist()}]
    return Scene.from_dict(raw)


@contextlib.contextmanager
def density_checked(scene):
    """A simulation whose initial density and pressure on the GPU were checked against
    float64 (released when the block ends)."""
    with Simulation(scene) as sim:
        sim.prepare()
        got = sim.state()
        rho, p = density_reference(scene, scene.positions - scene.domain.lo)
        np.testing.assert_allclose(got["density"], rho, rtol=1e-4, atol=1e-4 * rho.max())
        # Tait's B (ratio^7 - 1) cancels near rest density, where a float32 rounding of the
        # density moves the pressure by 7 B ratio^6 d ratio: the pressure is checked against
        # the float64 law of the GPU's own density within a few roundings, and against the
        # reference within what the density's measured difference from it moves it
        sph = scene.sph
        gpu_rho = got["density"].astype(np.float64)
        ratio = max(1.0, float(gpu_rho.max()) / sph.rest_density)
        slope = kernels.GAMMA * kernels.tait_b(sph.rest_density, sph.speed_of_sound) \
            * ratio ** 6 / sph.rest_density
        rounding = slope * sph.rest_density * 8 * np.finfo(np.float32).eps
        np.testing.assert_allclose(got["pressure"], kernels.tait_pressure(
            gpu_rho, sph.rest_density, sph.speed_of_sound), rtol=1e-5, atol=rounding)
        moved = slope * np.abs(gpu_rho - rho) + rounding
        np.testing.assert_array_less(np.abs(got["pressure"] - p),
                                     np.maximum(1e-3 * p, moved) + 1e-4 * max(p.max(), 1.0))
        yield sim


def summed_magnitudes(scene, positions, velocities):
    """Per particle, dt times the sum of the magnitudes of its fluid pair accelerations (in
    float64): what the float32 sum of those terms rounds against.  Opposite pressure pushes
    of close random neighbours cancel to a small net change, while the rounding of their sum
    stays a few float32 steps of the terms themselves."""
    from fluidbench.stages.force import _pair_accelerations

    x = np.asarray(positions, dtype=np.float64)
    v = np.asarray(velocities, dtype=np.float64)
    rho, p = density_reference(scene, x)
    i, j = neighbour_pairs(scene, x)
    per_pair = _pair_accelerations(scene, np.arange(len(i)), x[i] - x[j], v[i], v[j], rho[i],
                                   rho[j], p[i], p[j], len(i))
    return scene.sph.dt * np.bincount(i, weights=np.linalg.norm(per_pair, axis=1),
                                      minlength=len(x))


def held_f32(values):
    """``values`` as the GPU holds them once uploaded: rounded to float32, read as float64."""
    return np.asarray(values, dtype=np.float32).astype(np.float64)


def assert_step_matches_reference(scene):
    """One GPU step against the float64 step: positions within 1e-5 of the domain size;
    velocities within 1e-5 of the largest, or 16 float32 steps of the summed magnitude of a
    particle's pair terms where those cancel (:func:`summed_magnitudes`).  Returns the GPU's
    state after the step."""
    with Simulation(scene) as sim:
        sim.step(1)
        got = sim.state()
    # the reference steps from the float32 inputs the GPU was given: two random particles a
    # few float32 steps apart push each other hard, and the upload's rounding of their offset
    # would move that push by more than the pass's own rounding
    local = held_f32(scene.positions - scene.domain.lo)
    velocities = held_f32(scene.velocities)
    ref = step_reference(scene, local, velocities)
    size = float(np.max(scene.domain.extent))
    np.testing.assert_allclose(got["position"], ref["position"] + scene.domain.lo, rtol=0,
                               atol=1e-5 * size)
    vscale = max(1.0, float(np.abs(ref["velocity"]).max()))
    rounding = 16 * np.finfo(np.float32).eps * summed_magnitudes(scene, local, velocities)
    error = np.abs(got["velocity"] - ref["velocity"])
    np.testing.assert_array_less(error, np.broadcast_to(1e-5 * vscale + rounding[:, None],
                                                        error.shape))
    np.testing.assert_allclose(got["density"], ref["density"], rtol=1e-4)
    return got


def analytic_field(kind, samples, rng):
    """(grid, (phi, grad phi), facts) of a sphere, a torus, blobs or noise over [-1, 1]^3."""
    grid = SampleGrid.from_bounds((-1.0, -1.0, -1.0), (1.0, 1.0, 1.0), samples)
    x = np.linspace(-1.0, 1.0, samples)
    X, Y, Z = np.meshgrid(x, x, x, indexing="ij")
    if kind == "sphere":
        centre = rng.uniform(-0.05, 0.05, size=3)
        radius = rng.uniform(0.55, 0.65)
        values = radius - np.sqrt((X - centre[0]) ** 2 + (Y - centre[1]) ** 2
                                  + (Z - centre[2]) ** 2)
        return grid, from_volume(values, grid.spacing), {"radius": radius}
    if kind == "torus":
        big, small = rng.uniform(0.5, 0.6), rng.uniform(0.18, 0.25)
        values = small - np.sqrt((np.sqrt(X**2 + Z**2) - big) ** 2 + Y**2)
        return grid, from_volume(values, grid.spacing), {}
    if kind == "blob":
        values = np.zeros_like(X)
        for _ in range(6):
            c = rng.uniform(-0.5, 0.5, size=3)
            w = rng.uniform(0.15, 0.35)
            values += np.exp(-((X - c[0]) ** 2 + (Y - c[1]) ** 2 + (Z - c[2]) ** 2) / w**2)
        return grid, from_volume(values - 0.4, grid.spacing), {}
    if kind == "noise":
        # every case, ambiguous faces included; the zero border keeps the surface inside
        values = rng.normal(size=X.shape)
        values[[0, -1], :, :] = values[:, [0, -1], :] = values[:, :, [0, -1]] = -1.0
        return grid, from_volume(values, grid.spacing), {}
    raise ValueError(kind)


def assert_same_mesh(got, want, spacing):
    """The same triangles on the same grid edges, at the same places to float32."""
    np.testing.assert_array_equal(got.triangle_set(), want.triangle_set())
    np.testing.assert_array_equal(got.edges, want.edges)
    np.testing.assert_allclose(got.vertices, want.vertices, rtol=0, atol=1e-5 * max(spacing))
    np.testing.assert_allclose(got.normals, want.normals, rtol=0, atol=1e-4)


def gpu_marching_cubes(field, grid, iso, form="geometry", closed=False):
    """One form's mesh of a field, the form by name."""
    return gpu_form(field, grid, iso, MESH_METHODS[form].vertex, closed)


# --------------------------------------------------------------------------- the page


PHONE = {"width": 390, "height": 844}
FINISHED = "() => ['done', 'failed'].includes(window.fluidbench?.state?.phase)"


#: The session's quick reproduce while it runs: its process, folder and log files.
_REPRODUCE: dict = {}


def pytest_collection_modifyitems(session, config, items):
    """The tests that read the session's quick reproduce run last, and the reproduce starts
    as soon as the tests are collected: its own process runs beside every other test (about
    four minutes of the suite's on a 2-core machine) instead of before the first that needs
    it."""
    needs = [item for item in items if "reproduced" in getattr(item, "fixturenames", ())]
    if not needs:
        return
    items[:] = [item for item in items if item not in needs] + needs
    factory = config._tmp_path_factory  # the session's tmp_path_factory, before any fixture
    out, cache = factory.mktemp("reproduced"), factory.mktemp("cache")
    env = {**os.environ, "XDG_CACHE_HOME": str(cache)}
    logs = [open(out.parent / f"reproduce.{name}", "w+") for name in ("out", "err")]  # noqa: SIM115
    process = subprocess.Popen([sys.executable, "-m", "fluidbench.cli", "reproduce",
                                "--profile", "quick", "--out", str(out), "--device-label",
                                "test-device"], stdout=logs[0], stderr=logs[1], text=True,
                               env=env, cwd=out)
    _REPRODUCE.update(process=process, out=out, logs=logs)


def pytest_sessionfinish(session, exitstatus):
    """The reproduce is stopped if the session ends before it does (-x, an interrupt)."""
    process = _REPRODUCE.get("process")
    if process is not None and process.poll() is None:
        process.kill()
        process.wait()
    for log in _REPRODUCE.get("logs", ()):
        log.close()


@pytest.fixture(scope="session")
def reproduced():
    """``fluidbench reproduce --profile quick`` once a session, as a user runs it (its own
    process, started at collection): every experiment natively (device ``test-device``),
    then the browser's in headless Chromium where this machine has one (``serve
    --headless``'s run: device SwiftShader).  test_bench reads the whole folder,
    test_web_jobs the browser's rows."""
    process, out, logs = _REPRODUCE["process"], _REPRODUCE["out"], _REPRODUCE["logs"]
    try:
        process.wait(timeout=900)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()
    texts = []
    for log in logs:
        log.seek(0)
        texts.append(log.read())
    return subprocess.CompletedProcess(process.args, process.returncode, *texts), out


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    """This machine's headless Chromium (WebGL2 on SwiftShader), a phone's screen wide."""
    from playwright.sync_api import sync_playwright

    from fluidbench.web import headless

    with sync_playwright() as playwright:
        context = playwright.chromium.launch_persistent_context(
            tmp_path_factory.mktemp("chromium"), executable_path=headless.CHROMIUM,
            headless=True, args=list(headless.ARGS), viewport=PHONE)
        yield context
        context.close()


@pytest.fixture
def page(browser):
    page = browser.new_page()
    yield page
    page.close()


def open_page(page, app, query="autorun=1&results=1"):
    """The page of ``app`` run to its end (results kept); its state."""
    page.goto(f"{app.url}?{query}")
    page.wait_for_function(FINISHED, timeout=90_000)
    return page.evaluate("() => window.fluidbench.state")
