"""The web runner's server: it serves the page, hands out jobs and their records, and stores
the rows a browser posts in the same results CSVs the native harness writes.

What a browser may do is small and checked: it reads the page's own files (from the package's
``static`` folder and nowhere else), the job list and each job's record, and it posts rows.  A
post carries the token the page was served with (new for every run of the server, so a page
of another server or another site cannot write), is at most :data:`MAX_BODY` bytes, and is
validated whole against the jobs it answers before any of it is written; rows are appended with
:func:`fluidbench.bench.results.append`, under its lock.  A post that is retried after a lost
answer (the same batch id) is stored once.

The job source is the one thing outside: an object with ``jobs(profile)`` and
``record(job_id, choice)`` (:class:`JobSource`; a ``tuned`` job's record is asked for with the
page's fastest tune job, ``GET /api/record?id=JOB&choice=TUNE_JOB``, and only such a
job's).  Every call to a source is made on one thread of the process, the same for every
server and every call, one call at a time (:func:`on_source_thread`): the GL context
(:func:`fluidbench.gl.context`) is one per process and current on the thread that made it.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import http.server
import ipaddress
import json
import math
import re
import secrets
import socket
import threading
import urllib.parse
from collections.abc import Callable, Iterator, Mapping, Sequence
from datetime import datetime
from pathlib import Path
from typing import Any, Protocol

from fluidbench import outputs
from fluidbench.bench import results
from fluidbench.errors import FluidbenchError, InputError, one_line
from fluidbench.limits import MAX_CELLS, MAX_PARTICLES, MAX_SAMPLES
from fluidbench.web.jobs import NativeJobs
from fluidbench.web.record import PREVIEW, TUNE

STATIC = Path(__file__).resolve().parent / "static"

#: Largest body a post may have: a job's rows are a few hundred lines of a few hundred bytes.
MAX_BODY = 4 << 20
#: Longest text a posted cell may hold (a renderer string, a note).
MAX_CELL = 1000
#: Seconds a connection may stay silent before the server drops it.
SOCKET_TIMEOUT = 30.0

_TOKEN = "{{token}}"
_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
          ".css": "text/css; charset=utf-8", ".png": "image/png", ".svg": "image/svg+xml",
          ".json": "application/json"}
_BATCH = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.:-]{0,99}$")
# the page's own files and the server's answers, nothing from anywhere else; isolated from
# other origins, so performance.now() resolves 5 us instead of 100 (on 127.0.0.1 and https)
_HEADERS = {
    "Content-Security-Policy": "default-src 'self'; img-src 'self' data:; object-src 'none'; "
                               "base-uri 'none'; frame-ancestors 'none'",
    "Cross-Origin-Opener-Policy": "same-origin",
    "Cross-Origin-Embedder-Policy": "require-corp",
    "Cross-Origin-Resource-Policy": "same-origin",
    "X-Content-Type-Options": "nosniff",
    "Cache-Control": "no-store",
    "Referrer-Policy": "no-referrer",
}
_RANGES = {"N": MAX_PARTICLES, "C": MAX_CELLS, "S": MAX_SAMPLES}
_JOB_KEYS = {"id": str, "experiment": str, "variant": str, "point": str, "stages": list,
             "frame": bool, "warmup": int, "repeats": int, "columns": dict, "available": bool,
             "reason": str}


class JobSource(Protocol):
    """Where jobs come from (:class:`fluidbench.web.jobs.NativeJobs`, the native recorder).

    ``jobs(profile)`` lists the jobs of a profile, in the order the page runs them: dicts with
    ``id``, ``experiment``, ``variant``, ``point`` (the sweep point's key, as the native rows'
    ``point``), ``stages`` (those posted, in pipeline order), ``frame`` (the whole repetition
    is also posted as stage ``frame``), ``warmup``, ``repeats``, ``columns`` (CSV columns that
    describe the point: N, C, S, scene, query, ...), ``available`` and ``reason`` (why not,
    when not), and optionally ``done``, ``tuned`` (recorded with the page's own tuning:
    the fastest of the jobs of experiment ``tune``) and, of a tune job, ``tune`` (its
    combination, as the tuned jobs' rows name it).  A job with id ``preview`` is shown,
    never posted.  ``record(job_id, choice)`` is that job's record
    (:mod:`fluidbench.web.record`; ``choice``: for a tuned job, the id of that fastest tune
    job); it raises a :class:`fluidbench.errors.FluidbenchError` for a point that cannot be
    recorded.
    """

    def jobs(self, profile: str) -> list[dict[str, Any]]: ...

    def record(self, job_id: str, choice: str | None = None) -> dict[str, Any]: ...


def native_source() -> JobSource:
    """The jobs of the native pipeline, recorded as the page asks for them."""
    return NativeJobs()


_SOURCE_THREAD = concurrent.futures.ThreadPoolExecutor(1, "fluidbench-jobs")


def on_source_thread(fn: Callable[..., Any], *args: Any) -> Any:
    """``fn(*args)`` on the thread every job source is called on (made at the first call,
    kept for the process), waiting for its result; native work that must share the source's
    GL context (a test's reference run) goes here too."""
    return _SOURCE_THREAD.submit(fn, *args).result()


class BadRequest(Exception):
    """A request the server refuses: the status and one line of why."""

    def __init__(self, status: int, reason: str) -> None:
        super().__init__(reason)
        self.status = status


def check_jobs(jobs: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """The source's jobs, each checked for the keys and types the page and the row checks
    rely on (a source that breaks them is a bug: it fails at the start, not at a post)."""
    out, ids = [], set()
    for k, job in enumerate(jobs):
        for key, kind in _JOB_KEYS.items():
            if not isinstance(job.get(key), kind) or (kind is int and isinstance(job[key], bool)):
                raise TypeError(f"job {k} ({job.get('id')!r}): {key} must be a {kind.__name__}")
        if job["id"] in ids:
            raise ValueError(f"job {k}: id {job['id']!r} is listed twice")
        ids.add(job["id"])
        if not results.safe_name(job["experiment"]):
            raise ValueError(f"job {job['id']!r}: experiment {job['experiment']!r} is not a "
                             "plain name")
        unknown = [s for s in job["stages"] if s not in results.STAGES or s == "frame"]
        if unknown or not job["stages"]:
            raise ValueError(f"job {job['id']!r}: stages {job['stages']} (one or more of "
                             f"{', '.join(s for s in results.STAGES if s != 'frame')})")
        extra = [c for c in job["columns"] if c not in results.COLUMNS]
        if extra:
            raise ValueError(f"job {job['id']!r}: columns {extra} are not results columns")
        if job["warmup"] < 0 or job["repeats"] < 1:
            raise ValueError(f"job {job['id']!r}: warmup {job['warmup']}, repeats "
                             f"{job['repeats']}")
        tuned = job.get("tuned", False)
        if not isinstance(tuned, bool):
            raise TypeError(f"job {k} ({job['id']!r}): tuned must be a bool")
        out.append({**job, "done": bool(job.get("done", False)), "tuned": tuned})
    if any(job["tuned"] and job["available"] for job in out) and not any(
            j["experiment"] == TUNE for j in out):
        raise ValueError(f"a tuned job needs the {TUNE} jobs that choose for it")
    return out


def stages_of(job: Mapping[str, Any]) -> list[str]:
    """The stages a job's rows have: its own, then ``frame`` when the whole repetition is."""
    return [*job["stages"], *(["frame"] if job["frame"] else [])]


class Server:
    """The web runner on ``host:port`` (port 0: a free one), serving ``source``'s jobs of
    ``profile`` and storing rows under ``out``.  ``start()`` serves from a thread, ``stop()``
    (or leaving a ``with`` block) ends it after the post in progress; ``log`` gets one line
    per stored or refused post."""

    def __init__(self, source: JobSource, out: str | Path, profile: str = "default",
                 host: str = "127.0.0.1", port: int = 8000, device_label: str | None = None,
                 resume: bool = False, static: Path = STATIC,
                 log: Callable[[str], None] | None = None) -> None:
        self.out = outputs.output_folder(out)
        self.profile = profile
        self.device_label = device_label
        self.resume = resume
        self.log = log or (lambda line: None)
        self.files = _static_files(static)
        self.token = secrets.token_urlsafe(24)
        self.commit = results.commit()
        self.stored_rows = 0
        self.stored_batches = 0
        self._write = threading.Lock()
        self._thread: threading.Thread | None = None
        self.source = source
        self.jobs = check_jobs(on_source_thread(source.jobs, profile))
        self.postable = {(j["experiment"], j["variant"], j["point"]): j
                         for j in self.jobs if j["id"] != PREVIEW}
        self.native_devices = native_devices(self.out)
        if device_label in self.native_devices:
            raise InputError(f"--device-label {device_label!r} already names native rows in "
                             f"{self.out / 'data'}: give this browser a name of its own")
        self.httpd = _HTTPServer((host, port), _Handler, self)

    # ------------------------------------------------------------------ running

    @property
    def port(self) -> int:
        return int(self.httpd.server_address[1])

    @property
    def host(self) -> str:
        return str(self.httpd.server_address[0])

    @property
    def url(self) -> str:
        host = "127.0.0.1" if self.host in ("0.0.0.0", "") else self.host
        return f"http://{host}:{self.port}/"

    def start(self) -> Server:
        self._thread = threading.Thread(target=self.httpd.serve_forever, name="fluidbench-serve",
                                        kwargs={"poll_interval": 0.1}, daemon=True)
        self._thread.start()
        return self

    def serve_forever(self) -> None:
        """Serve on this thread until interrupted (Ctrl-C, SIGTERM)."""
        self.httpd.serve_forever(poll_interval=0.2)

    def stop(self) -> None:
        """Stop taking requests; a post being written finishes first."""
        if self._thread is not None:
            self.httpd.shutdown()
            self._thread.join()
            self._thread = None
        with self._write:
            self.httpd.server_close()

    def __enter__(self) -> Server:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ answers

    def page(self, name: str) -> tuple[bytes, str]:
        """A static file by its plain name (``""`` is the page), the token in the page."""
        name = name or "index.html"
        if name not in self.files:
            raise BadRequest(404, f"no such file: /{one_line(name[:100])}")
        body = self.files[name]
        if name == "index.html":
            body = body.replace(_TOKEN.encode(), self.token.encode())
        return body, _TYPES.get(Path(name).suffix, "application/octet-stream")

    def job_list(self, device: str | None) -> dict[str, Any]:
        """The jobs, each ``done`` where ``--resume`` finds it measured completely by this
        device (the label, or the name the page reports) with this profile."""
        if device is not None and not _printable(device, 100):
            raise BadRequest(400, "device: must be 1..100 printable characters")
        self.check_device(device, "device")
        jobs = [dict(job) for job in self.jobs]
        mine = self.device_label or device
        if self.resume and mine:
            done: dict[tuple[str, int, tuple[str, ...]], set[str]] = {}
            for job in jobs:
                key = (job["experiment"], job["repeats"], tuple(stages_of(job)))
                if key not in done:
                    path = results.csv_path(self.out, job["experiment"])
                    done[key] = results.measured_points(path, mine, self.profile, key[1], key[2])
                job["done"] = job["done"] or job["point"] in done[key]
            noted: dict[str, set[str]] = {}  # points already posted without a time, and why
            for job in jobs:
                if job["available"] or job["id"] == PREVIEW:
                    continue
                name = job["experiment"]
                if name not in noted:
                    noted[name] = self._noted_points(name, mine)
                job["done"] = job["done"] or job["point"] in noted[name]
            # the tuning and the jobs that run its choice are one run: both are skipped once
            # every tuned job is measured, or all of them are measured again
            tuned = [job for job in jobs if job["tuned"] and job["available"]]
            again = not all(job["done"] for job in tuned)
            for job in jobs:
                if job["experiment"] == TUNE or job in tuned:
                    job["done"] = not again
        return {"profile": self.profile, "device_label": self.device_label,
                "resume": self.resume, "commit": self.commit, "jobs": jobs}

    def _noted_points(self, experiment: str, device: str) -> set[str]:
        """Points of ``experiment`` this device's rows (this profile) give a note and no
        time: a resumed page does not post them again."""
        path = results.csv_path(self.out, experiment)
        if not path.exists():
            return set()
        rows = results.read_one(path)
        mine = rows[(rows["device"].astype(str) == device)
                    & (rows["profile"].astype(str) == self.profile) & rows["ms"].isna()]
        return set(mine["point"].dropna().astype(str))

    def check_device(self, device: object, where: str) -> None:
        """A browser's device name must not be one the folder's native rows carry (a browser
        on llvmpipe is llvmpipe too): its rows would be read as that device's newest run."""
        if self.device_label is None and device in self.native_devices:
            raise BadRequest(409, f"{where}: {device!r} already names the native rows in "
                                  f"{self.out / 'data'}; serve with --device-label NAME "
                                  f"for this browser (for example {device + ' (WebGL2)'!r})")

    def record(self, job_id: str, choice: str | None = None) -> dict[str, Any]:
        """A job's record; ``choice``, for a tuned job (and only for one): the tune job the
        page found fastest."""
        job = next((job for job in self.jobs if job["id"] == job_id), None)
        if job is None:
            raise BadRequest(404, f"no job {one_line(job_id[:100])!r}")
        if job["tuned"] != (choice is not None):
            raise BadRequest(400, f"record: job {job_id} is {'' if job['tuned'] else 'not '}"
                                  f"recorded with the page's tuning: "
                                  f"{'give' if job['tuned'] else 'no'} ?choice=TUNE_JOB")
        if choice is not None and not any(j["id"] == choice and j["experiment"] == TUNE
                                          for j in self.jobs):
            raise BadRequest(400, f"record: choice {one_line(choice[:100])!r} is not a "
                                  f"{TUNE} job")
        try:
            if choice is not None:
                return on_source_thread(self.source.record, job_id, choice)
            return on_source_thread(self.source.record, job_id)
        except FluidbenchError as exc:  # a point this pipeline cannot record: the page notes it
            raise BadRequest(422, f"job {job_id}: {one_line(str(exc))}") from None

    def post(self, body: bytes) -> dict[str, Any]:
        """Store one batch of rows: all of it or, on any error, none."""
        try:
            payload = json.loads(body.decode("utf-8"), parse_constant=_not_finite)
        except (UnicodeDecodeError, json.JSONDecodeError, ValueError) as exc:
            raise BadRequest(400, f"not JSON: {one_line(str(exc))}") from None
        if not isinstance(payload, dict):
            raise BadRequest(400, "the body must be an object {token, batch, rows}")
        token = payload.get("token")
        if not isinstance(token, str) or not secrets.compare_digest(token, self.token):
            raise BadRequest(403, "wrong or missing token: reload the page from this server")
        batch = payload.get("batch")
        if not isinstance(batch, str) or not _BATCH.match(batch):
            raise BadRequest(400, "batch: must be an id of 1..100 letters, digits, '_.:-'")
        rows = payload.get("rows")
        if not isinstance(rows, list) or not rows:
            raise BadRequest(400, "rows: must be a non-empty list")
        checked = [self.check_row(k, row) for k, row in enumerate(rows)]
        experiments = {row["experiment"] for row in checked}
        if len(experiments) > 1:
            raise BadRequest(400, f"rows: one batch holds one experiment's rows, not "
                                  f"{', '.join(sorted(experiments))}")
        path = results.csv_path(self.out, experiments.pop())
        with self._write, self._batches() as stored:
            if batch in stored:
                return {"stored": 0, "duplicate": True}
            results.append(path, checked)
            stored.append(batch)
            self.stored_rows += len(checked)
            self.stored_batches += 1
        first = checked[0]
        self.log(f"stored {len(checked)} rows of {first['experiment']} {first['point']} "
                 f"({first['device']})")
        return {"stored": len(checked), "duplicate": False}

    @contextlib.contextmanager
    def _batches(self) -> Iterator[list[str]]:
        """The ids of the batches stored under ``out``, to add to: the file is rewritten
        whole after the rows are appended.  Its own lock (``results.append`` takes the data
        folder's) keeps two servers on one folder from storing one batch twice.  A kill
        between the two writes leaves a retry to store the rows again, byte for byte the
        same, which :func:`fluidbench.bench.results.read` counts once."""
        path = self.out / "web" / "batches.txt"
        with results.locked(path):
            try:
                stored = path.read_text().split()
            except FileNotFoundError:
                stored = []
            before = len(stored)
            yield stored
            if len(stored) != before:
                outputs.write_text(path, "".join(f"{b}\n" for b in stored))

    def check_row(self, k: int, row: object) -> dict[str, Any]:
        """A posted row as it may be stored, or :class:`BadRequest` naming row ``k`` and the
        column."""
        where = f"rows[{k}]"
        if not isinstance(row, dict):
            raise BadRequest(400, f"{where}: not an object")
        unknown = [c for c in row if c not in results.COLUMNS]
        if unknown:
            raise BadRequest(400, f"{where}: unknown column {one_line(str(unknown[0]))[:60]!r}")
        out: dict[str, Any] = {}
        for column, value in row.items():
            out[column] = _cell(where, column, value)
        for column in results.FILLED:
            if out.get(column) in (None, ""):
                raise BadRequest(400, f"{where}: {column} is empty")
        key = (out["experiment"], out["variant"], out["point"])
        job = self.postable.get(key)
        if job is None:
            raise BadRequest(400, f"{where}: no job of this server measures experiment "
                                  f"{key[0]!r}, variant {key[1]!r}, point {key[2]!r}")
        if out["stage"] not in stages_of(job):
            raise BadRequest(400, f"{where}: stage {out['stage']!r} is not one of job "
                                  f"{job['id']}'s ({', '.join(stages_of(job))})")
        if not out["repeat"] < job["repeats"]:
            raise BadRequest(400, f"{where}: repeat {out['repeat']} of {job['repeats']} "
                                  "repetitions")
        if out.get("profile") != self.profile:
            raise BadRequest(400, f"{where}: profile {out.get('profile')!r}, this server's "
                                  f"is {self.profile!r}")
        if self.device_label is not None and out["device"] != self.device_label:
            raise BadRequest(400, f"{where}: device {out['device']!r}, this server's label "
                                  f"is {self.device_label!r}")
        self.check_device(out["device"], f"{where}: device")
        if out.get("commit") != self.commit:
            raise BadRequest(400, f"{where}: commit {out.get('commit')!r}, this server's is "
                                  f"{self.commit!r} (the page of another server or version)")
        if not _RUN_ID.fullmatch(str(out.get("run", ""))):
            raise BadRequest(400, f"{where}: run must be a run id like "
                                  "20261216T141329.123456Z-3fa9c1")
        try:
            datetime.fromisoformat(str(out.get("timestamp", "")))
        except ValueError:
            raise BadRequest(400, f"{where}: timestamp must be an ISO 8601 time") from None
        for column, value in job.get("columns", {}).items():
            # the sizes that describe the point are the job's (a row cannot claim others)
            if column in ("N", "C", "S") and column in out and out[column] != value:
                raise BadRequest(400, f"{where}: {column} = {out[column]!r}, job "
                                      f"{job['id']} measures {column} = {value!r}")
        if out.get("ms") in (None, ""):
            if out.get("note") in (None, ""):
                raise BadRequest(400, f"{where}: a row without ms needs a note saying why")
        elif out.get("clock") not in ("wall", "gpu"):
            raise BadRequest(400, f"{where}: clock must be 'wall' or 'gpu'")
        return out


def native_devices(out: Path) -> set[str]:
    """The devices of the native rows already in ``out/data`` (a renderer that is not a
    browser's ``WebGL2 ...``)."""
    devices: set[str] = set()
    for path in sorted((Path(out) / "data").glob("*.csv")):
        try:
            rows = results.read_one(path)
        except FluidbenchError:
            continue  # a file the report would refuse names no device here
        native = ~rows["renderer"].fillna("").astype(str).str.startswith("WebGL2 ")
        devices.update(rows.loc[native, "device"].dropna().astype(str))
    return devices


def _cell(where: str, column: str, value: object) -> object:
    """One posted cell checked: numbers where the schema has numbers, bounded printable text
    elsewhere; empty (null or "") anywhere but the filled columns."""
    if value is None or value == "":
        return ""
    if column in results.INTEGERS:
        if isinstance(value, bool) or not isinstance(value, int | float) \
                or not math.isfinite(value) or value != int(value):
            raise BadRequest(400, f"{where}: {column} must be an integer, got {value!r:.40}")
        limit = _RANGES.get(column, 1 << 53)
        if not 0 <= value <= limit:
            raise BadRequest(400, f"{where}: {column} = {int(value)} is out of range "
                                  f"0..{limit}")
        return int(value)
    if column in results.NUMBERS:
        if isinstance(value, bool) or not isinstance(value, int | float) \
                or not math.isfinite(value):
            raise BadRequest(400, f"{where}: {column} must be a finite number, got "
                                  f"{value!r:.40}")
        if column == "ms" and not value > 0:
            raise BadRequest(400, f"{where}: ms must be > 0 (or empty, with a note)")
        return value
    if not isinstance(value, str) or not _printable(value, MAX_CELL):
        raise BadRequest(400, f"{where}: {column} must be text of at most {MAX_CELL} "
                              "printable characters")
    if value[0] in _FORMULA:
        # a spreadsheet that opens the CSV would run it (=HYPERLINK(...), @SUM(...))
        raise BadRequest(400, f"{where}: {column} must not start with {value[0]!r}")
    return value


#: A run id as :func:`fluidbench.bench.results.new_run_id` and the page make them.
_RUN_ID = re.compile(r"\d{8}T\d{6}\.\d{6}Z-[0-9a-f]{6}")
#: What a spreadsheet reads as the start of a formula in a text cell.
_FORMULA = ("=", "+", "@")


def _printable(text: str, limit: int) -> bool:
    return 0 < len(text) <= limit and text.isprintable() and text.strip() == text


def _not_finite(name: str) -> object:
    raise ValueError(f"{name} is not a finite number")


def _static_files(folder: Path) -> dict[str, bytes]:
    """The page's files, read once: plain names of regular files directly in ``folder``,
    never a link or a subfolder, so no request names anything else on the machine."""
    files = {}
    for path in sorted(folder.iterdir()):
        if path.is_file() and not path.is_symlink() and path.suffix in _TYPES:
            files[path.name] = path.read_bytes()
    if "index.html" not in files:
        raise InputError(f"serve: {folder} has no index.html (a broken installation)")
    return files


# --------------------------------------------------------------------------- HTTP


class _HTTPServer(http.server.ThreadingHTTPServer):
    daemon_threads = True

    def __init__(self, address: tuple[str, int], handler: type, app: Server) -> None:
        self.app = app
        try:
            super().__init__(address, handler)
        except OSError as exc:
            raise InputError(f"serve: cannot listen on {address[0]}:{address[1]} "
                             f"({exc.strerror or exc})") from None
        except OverflowError:
            raise InputError(f"serve: --port {address[1]} is not a port (0..65535)") from None


class _Handler(http.server.BaseHTTPRequestHandler):
    server: _HTTPServer
    timeout = SOCKET_TIMEOUT
    server_version = "fluidbench"
    sys_version = ""

    def log_message(self, format: str, *args: Any) -> None:
        pass  # a line per request would bury the lines that matter

    def do_GET(self) -> None:
        self._answer(self._get)

    def do_POST(self) -> None:
        self._answer(self._post)

    def _host_checked(self) -> None:
        """Requests name this server by an address (or localhost), never by another name: a
        page of some other site whose name was made to point here (DNS rebinding) is refused
        before it can read the token."""
        host = self.headers.get("Host", "")
        name = urllib.parse.urlsplit(f"//{host}").hostname or ""
        if not self.path.startswith("/"):
            raise BadRequest(400, "a request names a path, not a whole URL")
        if name == "localhost":
            return
        try:
            ipaddress.ip_address(name)
        except ValueError:
            raise BadRequest(403, f"Host {one_line(host[:100])!r} is not an address of this "
                                  "server") from None

    def _get(self) -> tuple[int, bytes, str]:
        self._host_checked()
        app = self.server.app
        url = urllib.parse.urlsplit(self.path)
        try:
            query = urllib.parse.parse_qs(url.query, max_num_fields=8)
        except ValueError:  # more fields than any request of the page's has
            raise BadRequest(400, "the query has more than 8 fields") from None
        path = urllib.parse.unquote(url.path)
        if path == "/api/jobs":
            return _json(200, app.job_list(_one(query, "device")))
        if path == "/api/record":
            job = _one(query, "id")
            if job is None:
                raise BadRequest(400, "record: give ?id=JOB")
            return _json(200, app.record(job, _one(query, "choice")))
        if not path.startswith("/") or "/" in path[1:]:
            raise BadRequest(404, f"no such file: {one_line(path[:100])}")
        body, kind = app.page(path[1:])
        return 200, body, kind

    def _post(self) -> tuple[int, bytes, str]:
        self._host_checked()
        app = self.server.app
        if urllib.parse.urlsplit(self.path).path != "/results":
            raise BadRequest(404, "post rows to /results")
        length = self.headers.get("Content-Length")
        if length is None or not length.isdigit():
            raise BadRequest(411, "a post needs a Content-Length")
        if int(length) > MAX_BODY:
            raise BadRequest(413, f"the body is {length} bytes, at most {MAX_BODY} are taken")
        body = self.rfile.read(min(int(length), MAX_BODY))
        return _json(200, {"ok": True, **app.post(body)})

    def _answer(self, handle: Callable[[], tuple[int, bytes, str]]) -> None:
        app = self.server.app
        try:
            status, data, kind = handle()
        except BadRequest as exc:
            status, data, kind = _json(exc.status, {"ok": False, "error": str(exc)})
            if self.command == "POST":
                app.log(f"refused a post from {self.client_address[0]}: {exc.status} {exc}")
        except FluidbenchError as exc:  # a CSV the resume check cannot read, a full disk
            status, data, kind = _json(500, {"ok": False, "error": one_line(str(exc))})
            app.log(f"error: {one_line(str(exc))}")
        except Exception as exc:  # a bug: the page stops with it, the server goes on
            reason = one_line(f"{type(exc).__name__}: {exc}")
            status, data, kind = _json(500, {"ok": False, "error": reason})
            app.log(f"error answering {self.command} {one_line(self.path[:100])}: {reason}")
        if status in (411, 413):
            self.close_connection = True  # the unread body must not be taken for a request
        try:
            self.send_response(status)
            self.send_header("Content-Type", kind)
            self.send_header("Content-Length", str(len(data)))
            for name, value in _HEADERS.items():
                self.send_header(name, value)
            if self.close_connection:
                self.send_header("Connection", "close")
            self.end_headers()
            self.wfile.write(data)
        except (TimeoutError, ConnectionError):
            self.close_connection = True  # the browser went away: nothing to tell it


def _json(status: int, value: object) -> tuple[int, bytes, str]:
    return status, json.dumps(value, allow_nan=False).encode(), "application/json"


def _one(query: Mapping[str, list[str]], key: str) -> str | None:
    values = query.get(key)
    return values[-1] if values else None


# --------------------------------------------------------------------------- where to open it


def lan_addresses() -> list[str]:
    """This machine's IPv4 addresses other than loopback, for a phone on the same network:
    each interface's, read with Linux's SIOCGIFADDR (no name is resolved, nothing is sent;
    elsewhere the list is empty and the user reads the address off the system)."""
    try:
        import fcntl
        import struct
    except ImportError:
        return []
    found = []
    with contextlib.suppress(OSError), socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for _, name in socket.if_nameindex():
            request = struct.pack("256s", name.encode()[:15])
            with contextlib.suppress(OSError):
                reply = fcntl.ioctl(s.fileno(), 0x8915, request)  # SIOCGIFADDR
                found.append(socket.inet_ntoa(reply[20:24]))
    return [a for a in dict.fromkeys(found) if not a.startswith("127.")]


def qr_text(url: str) -> str:
    """``url`` as a QR code drawn with block characters, for a phone's camera."""
    import io

    import segno

    text = io.StringIO()
    segno.make(url, error="m").terminal(out=text, compact=True, border=2)
    return text.getvalue()
