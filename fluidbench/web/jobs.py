"""The web runner's job source: the experiments' sweep points as jobs, and each job's record
taken from the native pipeline while it runs that point.

A job is one sweep point of an experiment (its TOML file and profile, as ``fluidbench run``
sweeps them).  Its record is made on request: the point's workload is built, warmed up and
repeated exactly as the harness does (:func:`fluidbench.bench.harness.measure`), on this
process's GL context, while a :class:`fluidbench.gl.Recorder` writes down what the vertex
backend issues; the page replays that.  The variants that need what WebGL2 lacks (compute
shaders, geometry shaders, atomics) are jobs too, with ``available`` false and the reason, so
their rows say why they have no time; so are the points past a profile's browser cap
(:data:`BROWSER_CAPS`), which ``serve`` prints and every row of the profile has in ``config``.

Before the frame experiment's jobs come the browser's own tuning (experiment ``tune``): whole
frames of the frame experiment's first point under every combination of what WebGL2 runs
(:func:`fluidbench.tune.webgl2_knobs`), timed as any job; the page keeps the fastest, and the
``best`` frame jobs are recorded with that choice (``record(job, choice)``), as the native
``best`` runs what ``fluidbench tune`` chose on its device.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from fluidbench import gl, tune
from fluidbench.bench import catalog, harness, results, variants, workloads
from fluidbench.bench import experiment as experiments
from fluidbench.bench.experiment import Experiment, Point
from fluidbench.errors import InputError, PointError
from fluidbench.scene import QueryCoverageWarning, Scene
from fluidbench.web.record import FORMAT, HOST, PREVIEW, TUNE

#: The experiments a browser runs, in the order the page runs them: the report's figures,
#: then its two proposals.
EXPERIMENTS = ("sorting", "index_search", "update_vs_cells", "update_vs_particles",
               "scalar_field", "marching_cubes", "frame", "incremental_sort", "field_reuse")

#: The variants whose measured work is vertex passes and draws alone, by workload family (what
#: a workload computes only to judge the result, such as field_reuse's reference field, is
#: unrecorded native work).  Every other variant needs what WebGL2 lacks (``NEEDS``); the
#: recorder refuses such work too, so this table cannot promise a job the page could not
#: replay.
WEBGL2_VARIANTS: dict[str, tuple[str, ...]] = {
    # the counting sort needs atomics (a particle's rank in its cell); the incremental sort's
    # vertex form sizes its network by a count the host reads back (op choose)
    "sort": ("bitonic",), "index": ("binary-search",), "update": ("vertex", "incremental"),
    "field": ("full", "reuse"), "mesh": ("classic",),
    # best: as the page's own tuning chose (experiment "tune"); best-reuse needs compute
    "frame": ("report", "report-f16", "report-mediump", "best"),
    "coherent_sort": ("bitonic", "incremental"),
    # reuse in vertex passes scatters by the rasteriser (op read); reuse-compute lists the
    # cells and samples a changed particle reaches by atomics; full is the report's field
    # (the error's reference, the compute twin's, is the native host's)
    "field_reuse": ("full", "reuse"),
}
NEEDS = {"geometry": "geometry shaders",  # else compute shaders
         "counting": "atomics (each particle's place in its cell) and compute shaders",
         "reuse-compute": "atomics (the cells and samples a changed particle reaches, listed "
                          "once) and compute shaders"}
UNAVAILABLE = "not available in WebGL2"
#: The variants recorded with the choice of the browser's own tuning (experiment TUNE).
TUNED_VARIANTS = {"frame": ("best",)}


@dataclass(frozen=True)
class BrowserCap:
    """The largest sizes a profile's browser jobs run at, and the experiments it leaves to
    the native run: SwiftShader, a CPU renderer, replays a record several times slower than
    llvmpipe runs it (a 64K bitonic sort: 0.7 s against 0.1 s), so a profile sized for the
    native run's twenty minutes would take the browser far longer.  The points past it are
    listed without a time, saying so."""

    N: int
    S: int
    #: experiments, or "EXPERIMENT KEY=VALUE ...": the experiment's points with those values
    #: (``KEY=A|B``: either; ``variant=NAME`` names a variant)
    leaves_out: tuple[str, ...] = ()
    #: the most repetitions a job keeps (after its warm-ups), None: the profile's
    repeats: int | None = None

    def why_not(self, experiment: str, values: Mapping[str, Any], variant: str = "") -> str:
        """Why a point is past the cap, or "" when it is not."""
        values = {**values, "variant": variant}
        if any(self._leaves(left, experiment, values) for left in self.leaves_out) \
                or int(values.get("N", 0)) > self.N or int(values.get("S", 0)) > self.S:
            return f"past this profile's {self} (the page is not asked to run it)"
        return ""

    def settings(self, profile: experiments.Profile) -> experiments.Profile:
        """The profile's warm-ups and its repetitions, at most :attr:`repeats` of them."""
        if self.repeats is None or profile.repeats <= self.repeats:
            return profile
        return dataclasses.replace(profile, repeats=self.repeats)

    @staticmethod
    def _leaves(left: str, experiment: str, values: Mapping[str, Any]) -> bool:
        name, *where = left.split()
        return name == experiment and all(
            str(values.get(key)) in value.split("|")
            for key, value in (w.split("=", 1) for w in where))

    def __str__(self) -> str:
        repeats = f", repeats <= {self.repeats}" if self.repeats is not None else ""
        left = f", without {', '.join(self.leaves_out)}" if self.leaves_out else ""
        return f"browser cap N <= {self.N}, S <= {self.S}{repeats}{left}"


#: Profiles with a browser cap (``quick`` and ``full`` have none).  The default one keeps
#: the browser's part of ``make reproduce-figures`` within six minutes here, where the page
#: replays on SwiftShader, a CPU renderer, while each record is first taken natively (the
#: part took 5.4 minutes alone and 7.5 within a whole run before the last four trims): three
#: repetitions a job (after the warm-up) rather than five; incremental_sort on the dam-break
#: alone at three of its five time steps (each of its scenes first runs 0.05 s natively, and
#: each point takes the page about 10 s at 64K); update_vs_cells at C = 16, 32, 64, each a
#: whole 64K step (C = 8 took 26 s); scalar_field up to N = 16K (its 64K points took 45 s,
#: and frame, incremental_sort and field_reuse run the page at 64K); the frame at 64K in the
#: report's precision and the best pipeline (half storage and mediump at 16K); field reuse in
#: field_reuse alone (scalar_field's reuse is the same stage at one eps), at four of its six
#: eps, and its full field once (it is the same at every eps).
BROWSER_CAPS: dict[str, BrowserCap] = {
    "default": BrowserCap(N=65536, S=64, repeats=3, leaves_out=(
        "incremental_sort scene=drop", "incremental_sort dt_scale=0.5|2.0",
        "update_vs_cells C=8|12|24|48", "scalar_field N=65536", "scalar_field variant=reuse",
        "frame N=65536 variant=report-f16|report-mediump",
        "field_reuse variant=full eps_h=0.001|0.003|0.01|0.03|0.1",
        "field_reuse eps_h=0.001|0.03")),
}


#: The preview: the dam-break's surface drawn by the classic marching cubes while the page
#: runs (untimed, never posted): this many frames, each after this many steps.
PREVIEW_N, PREVIEW_S, PREVIEW_FRAMES, PREVIEW_STEPS = 4000, 32, 12, 4


@dataclass(frozen=True)
class _Job:
    experiment: Experiment
    point: Point
    warmup: int
    repeats: int
    config: dict[str, str] | None = None  # a tune job's combination


class NativeJobs:
    """``jobs(profile)`` lists every browser experiment's points as jobs; ``record(job_id)``
    runs one natively and returns its record.  Both are called on the server's source thread
    (the GL context's); nothing here touches GL before a record is asked for.
    ``experiments`` and ``overrides`` (``--set``) narrow what is listed."""

    def __init__(self, experiments: Sequence[str] = EXPERIMENTS,
                 overrides: Mapping[str, Any] | None = None) -> None:
        unknown = [name for name in experiments if name not in EXPERIMENTS]
        if unknown:
            raise InputError(f"serve: {', '.join(unknown)} has no browser jobs (those that "
                             f"do: {', '.join(EXPERIMENTS)})")
        self.names = tuple(experiments)
        self.overrides = dict(overrides or {})
        self._jobs: dict[str, _Job] = {}

    def jobs(self, profile: str) -> list[dict[str, Any]]:
        listed = [preview_job()]
        for name in self.names:
            exp = experiments.load(name)
            if profile not in exp.profiles:
                continue
            settings = exp.profiles[profile]
            if (cap := BROWSER_CAPS.get(profile)) is not None:
                settings = cap.settings(settings)
            overrides = {k: v for k, v in self.overrides.items() if k in exp.family.params}
            points = exp.points(profile, overrides)
            tuning = self._tune_jobs(exp, points, settings, profile) if name == "frame" else []
            listed += tuning
            for k, point in enumerate(points):
                job_id = f"{exp.name}.{k}"
                self._jobs[job_id] = _Job(exp, point, settings.warmup, settings.repeats)
                listed.append(_job(job_id, exp, point, settings, profile))
        return listed

    def _tune_jobs(self, frame: Experiment, points: Sequence[Point],
                   settings: experiments.Profile, profile: str) -> list[dict[str, Any]]:
        """The browser's tuning: the frame experiment's first point the page can run (the
        report's pipeline there), under every combination of what WebGL2 runs, each a job
        of experiment ``tune``; none where no point can run."""
        # the report's own pipeline (every experiment lists its own method first)
        runnable = (dataclasses.replace(p, variant=frame.variants[0]) for p in points)
        found = next(((p, job) for p in runnable
                      if (job := _job("", frame, p, settings, profile))["available"]), None)
        if found is None:
            return []
        point, base = found
        knobs = tune.webgl2_knobs()
        varied = [knob for knob, values in knobs.items() if len(values) > 1]
        listed = []
        for k, config in enumerate(tune.combinations(knobs)):
            job_id = f"{TUNE}.{k}"
            variant = "+".join(config[knob] for knob in varied)  # bitonic+linear+domain, ...
            self._jobs[job_id] = _Job(frame, point, settings.warmup, settings.repeats, config)
            # its own variant and point: the frame point's values under this combination
            mine = dataclasses.replace(point, experiment=TUNE, variant=variant)
            described = tune.describe(config)
            config_column = "; ".join(filter(None, [base["columns"].get("config"), described]))
            listed.append({**base, "id": job_id, "experiment": TUNE, "variant": variant,
                           "point": mine.key, "tune": described,
                           "columns": {**base["columns"], "config": config_column}})
        return listed

    def record(self, job_id: str, choice: str | None = None) -> dict[str, Any]:
        """The job's record; ``choice``: for a ``tuned`` job, the tune job whose
        combination the page found fastest."""
        if job_id == PREVIEW:
            return simulation_record(preview_scene(), PREVIEW_FRAMES, PREVIEW_STEPS)[0]
        job = self._jobs[job_id]
        values = job.point.values
        if job.config is not None:
            return workload_record(lambda: workloads.FrameWorkload(values, job.config),
                                   job.warmup, job.repeats)
        if _tuned(job.experiment, job.point.variant):
            chosen = self._jobs.get(choice or "")
            if chosen is None or chosen.config is None:
                raise InputError(f"job {job_id} runs the page's own tuning: give choice = the "
                                 f"{TUNE} job it found fastest, not {choice!r}")
            return workload_record(lambda: variants.BestFrameWorkload(
                values, reuse=False, choice=chosen.config, source="tuned in this browser"),
                job.warmup, job.repeats)
        return point_record(job.experiment, job.point, job.warmup, job.repeats)


def preview_job() -> dict[str, Any]:
    return {"id": PREVIEW, "experiment": "frame", "variant": PREVIEW, "point": PREVIEW,
            "stages": ["mesh"], "frame": False, "warmup": 0, "repeats": PREVIEW_FRAMES,
            "columns": {}, "available": True, "reason": ""}


def _job(job_id: str, exp: Experiment, point: Point, settings: experiments.Profile,
         profile: str) -> dict[str, Any]:
    cap = BROWSER_CAPS.get(profile)
    columns = {k: v for k, v in point.values.items() if k in results.COLUMNS}
    reason = ""
    if point.variant not in WEBGL2_VARIANTS[exp.workload]:
        reason = f"{UNAVAILABLE}: needs {NEEDS.get(point.variant, 'compute shaders')}"
    elif cap is not None and (why := cap.why_not(exp.name, point.values, point.variant)):
        reason = why
    else:
        try:
            columns.update(known_columns(exp, point.values))
        except PointError as exc:
            reason = str(exc)  # a scene that cannot run: no time natively either
    if cap is not None:
        columns["config"] = f"{cap} (profile {profile})"
    stages = [s for s in results.STAGES if s in exp.stages and s != "frame"]
    return {"id": job_id, "experiment": exp.name, "variant": point.variant,
            "point": point.key, "stages": stages, "frame": "frame" in exp.stages,
            "warmup": settings.warmup, "repeats": settings.repeats, "columns": columns,
            "available": not reason, "reason": reason, "tuned": _tuned(exp, point.variant)}


def _tuned(exp: Experiment, variant: str) -> bool:
    """Whether ``variant`` of ``exp`` is recorded with the page's own tuning."""
    return variant in TUNED_VARIANTS.get(exp.workload, ())


def known_columns(exp: Experiment, values: Mapping[str, Any]) -> dict[str, Any]:
    """The columns that describe a point before it runs, as the native rows have them, beyond
    its sweep values: of a simulation its actual N, h, neighbours and coverage
    (:func:`fluidbench.bench.workloads.point_columns`), and a coherent sort's dt (its
    neighbours and coverage are of the fluid in motion, known only after its warm run)."""
    if exp.workload in ("sort", "index"):
        return {}  # N and C are the sweep's
    scene = workloads.scaled_scene(values)
    if exp.workload == "coherent_sort":
        return {"N": scene.n, "h": scene.sph.smoothing_length,
                "dt": variants.coherent_dt(values)}
    return workloads.point_columns(values, scene)


# --------------------------------------------------------------------------- records


def envelope(recorder: gl.Recorder) -> dict[str, Any]:
    """The record of what ``recorder`` wrote down."""
    return {"format": FORMAT, "host": HOST, **recorder.parts()}


#: The columns of a point's native row that describe the work it did, not its time, by
#: workload family: a record carries them (``columns``) and the page's rows of that record
#: have them, as the work the page replays is that work (field reuse's tolerance, the samples
#: it recomputed, its error against the full field).
WORK_COLUMNS = {"field_reuse": ("eps", "updated", "dphi", "mesh_distance")}


def point_record(exp: Experiment, point: Point, warmup: int, repeats: int) -> dict[str, Any]:
    """One sweep point's record: its workload built, warmed up and repeated as the harness
    measures it, every repetition's ops (its fresh inputs, then its timed stages) recorded.
    A point the native run cannot finish (past the CFL bound, beyond the device) raises, as
    the harness gives it no time."""
    return workload_record(lambda: catalog.make(exp.workload, point.variant, point.values),
                           warmup, repeats, WORK_COLUMNS.get(exp.workload, ()))


def workload_record(make: Callable[[], workloads.Workload], warmup: int,
                    repeats: int, columns: Sequence[str] = ()) -> dict[str, Any]:
    """The record of the workload ``make()`` builds, measured as :func:`point_record` says;
    ``columns``: those of the native run's info the record carries."""
    recorder = gl.Recorder()
    with gl.recording(recorder):
        workload = make()
    try:
        with gl.recording(recorder):
            harness.measure(workload, warmup, repeats, before=recorder.repetition)
        info = workload.info()  # also the harness's check that no repetition broke the CFL
    finally:
        workload.close()
    record = envelope(recorder)
    record["columns"] = {name: info[name] for name in columns if name in info and (
        isinstance(info[name], str) or math.isfinite(info[name]))}
    return record


def preview_scene() -> Scene:
    """The dam-break at PREVIEW_N particles, its surface drawn every PREVIEW_STEPS steps."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", QueryCoverageWarning)
        return Scene.load("dam-break").scaled(PREVIEW_N).with_values(
            {"surface.samples": PREVIEW_S, "surface.method": "classic",
             "surface.every": PREVIEW_STEPS})


#: The arrays of a simulation's state a record names as its results.
STATE_RESULTS = ("pairs", "cell_start", "position", "velocity", "density", "ids", "clock")


def simulation_record(scene: Scene, repetitions: int, steps: int = 1
                      ) -> tuple[dict[str, Any], dict[str, bytes]]:
    """The record of a simulation of ``scene``, each repetition ``steps`` steps, and what the
    native run left in the record's results (:data:`STATE_RESULTS`, read back natively as
    the page reads them: each array's bytes)."""
    from fluidbench.pipeline import Simulation

    recorder = gl.Recorder()
    with gl.recording(recorder):
        sim = Simulation(scene)
    try:
        with gl.recording(recorder):
            for _ in range(repetitions):
                recorder.repetition()
                sim.step(steps)
        sim.check()
        native = {}
        for name in STATE_RESULTS:
            array = getattr(sim.gpu, name)
            front = array.front if isinstance(array, gl.PingPong) else array
            recorder.result(name, front)
            native[name] = front.read().tobytes()
    finally:
        sim.release()
    return envelope(recorder), native
