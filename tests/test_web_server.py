"""The web runner's server, without a browser: what it serves, what it refuses, and that the
rows it stores are whole, once, and never interleaved.  Every server listens on 127.0.0.1, on
a free port, and is stopped by the end of its test."""

from __future__ import annotations

import http.client
import json
import signal
import socket
import subprocess
import threading
import urllib.request

import pytest
import web_fakes
from web_fakes import FakeJobs, N, serve_argv, too_big

from fluidbench.bench import results
from fluidbench.errors import InputError
from fluidbench.web import server as web
from fluidbench.web.record import FORMAT
from fluidbench.web.server import MAX_BODY, STATIC, Server, check_jobs


@pytest.fixture
def served(tmp_path):
    with Server(FakeJobs(), tmp_path / "out", "quick", port=0) as app:
        yield app
    with pytest.raises(OSError):  # stopped: nothing listens on its port any more
        socket.create_connection(("127.0.0.1", app.port), timeout=2).close()


def request(app, method, path, body=None, headers=None):
    connection = http.client.HTTPConnection("127.0.0.1", app.port, timeout=20)
    try:
        connection.request(method, path, body=body, headers=headers or {})
        response = connection.getresponse()
        return response.status, dict(response.getheaders()), response.read()
    finally:
        connection.close()


def post(app, payload, raw=None):
    body = raw if raw is not None else json.dumps(payload).encode()
    status, _, data = request(app, "POST", "/results", body,
                              {"Content-Type": "application/json"})
    return status, json.loads(data)


def rows_of(app, repeat_count=2, run="20261216T120000.000000Z-abcdef", **change):
    """Valid rows of the fake's doubling job (sorting, bitonic), one per repetition."""
    job = next(j for j in app.jobs if j["id"] == "double")
    rows = []
    for repeat in range(repeat_count):
        row = {**job["columns"], "experiment": "sorting", "variant": "bitonic",
               "device": "SwiftShader", "renderer": "WebGL2 SwiftShader (HeadlessChrome 156)",
               "stage": "sort", "repeat": repeat, "ms": 1.5 + repeat, "clock": "wall",
               "commit": app.commit, "timestamp": "2026-12-16T12:00:00+00:00",
               "profile": "quick", "point": job["point"], "run": run}
        row.update(change)
        rows.append(row)
    return rows


def raw_exchange(app, data):
    """``data`` sent as it is, the whole answer read (the server closes the connection)."""
    with socket.create_connection(("127.0.0.1", app.port), timeout=10) as s:
        s.sendall(data)
        reply = b""
        while chunk := s.recv(65536):
            reply += chunk
    return reply.decode()


def stored(app, experiment="sorting"):
    path = results.csv_path(app.out, experiment)
    return results.read_one(path) if path.exists() else None


def still_serving(app):
    status, _, body = request(app, "GET", "/")
    return status == 200 and app.token.encode() in body


# --------------------------------------------------------------------------- what it serves


def test_page_carries_a_fresh_token_and_loads_nothing_from_elsewhere(served, tmp_path):
    status, headers, body = request(served, "GET", "/")
    assert status == 200 and headers["Content-Type"].startswith("text/html")
    assert f'<meta name="fluidbench-token" content="{served.token}">'.encode() in body
    assert "default-src 'self'" in headers["Content-Security-Policy"]
    for name in ("executor.js", "page.js", "style.css"):
        status, headers, body = request(served, "GET", f"/{name}")
        assert status == 200 and body == (STATIC / name).read_bytes()
    for name in STATIC.iterdir():  # no file of the page names another host
        text = name.read_text()
        assert "http://" not in text and "https://" not in text and "//cdn" not in text
    with Server(FakeJobs(), tmp_path / "other", "quick", port=0) as other:
        assert other.token != served.token


@pytest.mark.parametrize("path", [
    "/../server.py", "/%2e%2e/server.py", "/%2E%2E%2Fserver.py", "/..%2f..%2fetc%2fpasswd",
    "//etc/passwd", "/etc/passwd", "/static/../record.py", "/index.html/../../record.py",
    "/./index.html/", "/%00", "/%2fetc%2fpasswd", "/.%2e/.%2e/.%2e/etc/passwd",
    "http://127.0.0.1/../../etc/passwd",
])
def test_static_paths_outside_the_folder_are_refused(served, path):
    status, _, body = request(served, "GET", path)
    # a whole URL is refused before its path is read; every other path is not found
    assert status == (400 if path.startswith("http") else 404), path
    assert b"root:" not in body and b"import" not in body
    assert still_serving(served)


def test_links_and_subfolders_in_the_static_folder_are_not_served(tmp_path):
    static = tmp_path / "static"
    static.mkdir()
    (static / "index.html").write_text("<p>{{token}}</p>")
    secret = tmp_path / "secret.js"
    secret.write_text("the secret")
    (static / "link.js").symlink_to(secret)
    (static / "sub").mkdir()
    (static / "sub" / "x.js").write_text("below")
    with Server(FakeJobs(), tmp_path / "out", "quick", port=0, static=static) as app:
        for path in ("/link.js", "/sub/x.js", "/sub%2fx.js", "/sub"):
            status, _, body = request(app, "GET", path)
            assert status == 404 and b"secret" not in body and b"below" not in body, path
        assert still_serving(app)


def test_jobs_and_records_come_from_the_source(served):
    status, _, body = request(served, "GET", "/api/jobs?device=SwiftShader")
    listing = json.loads(body)
    assert status == 200
    assert listing["profile"] == "quick" and listing["device_label"] is None
    assert listing["resume"] is False and listing["commit"] == results.commit()
    assert [j["id"] for j in listing["jobs"]] == ["preview", "double", "compute", "triangle"]
    assert not any(j["done"] for j in listing["jobs"])
    status, _, body = request(served, "GET", "/api/record?id=double")
    record = json.loads(body)
    assert status == 200 and record["format"] == FORMAT and record["results"]["doubled"] == 1
    assert request(served, "GET", "/api/record?id=nothing")[0] == 404
    assert request(served, "GET", "/api/record")[0] == 400
    assert request(served, "GET", "/api/jobs?device=%0a")[0] == 400
    assert still_serving(served)


def test_a_tuned_jobs_record_takes_the_tune_job_it_runs_and_no_other_does(tmp_path):
    source = FakeJobs(web_fakes.tuned_jobs())
    with Server(source, tmp_path / "out", "quick", port=0) as app:
        listing = json.loads(request(app, "GET", "/api/jobs")[2])
        assert [j["tuned"] for j in listing["jobs"]] == [False, False, True]
        status, _, body = request(app, "GET", "/api/record?id=best&choice=tune.1")
        assert status == 200 and json.loads(body)["format"] == FORMAT
        for query, message in (("id=best", "give ?choice=TUNE_JOB"),
                               ("id=best&choice=best", "is not a tune job"),
                               ("id=tune.0&choice=tune.1", "no ?choice=TUNE_JOB")):
            status, _, body = request(app, "GET", f"/api/record?{query}")
            assert status == 400 and message in json.loads(body)["error"], body
        assert [c for c in source.calls if c[0] == "record"] == [("record", "best", "tune.1")]
    with pytest.raises(ValueError, match="a tuned job needs the tune jobs"):
        check_jobs(web_fakes.tuned_jobs()[2:])
    # one that cannot run here (past a browser cap, say) needs no tuning
    (unavailable,) = web_fakes.tuned_jobs()[2:]
    unavailable.update(available=False, reason="past this profile's browser cap")
    assert check_jobs([unavailable])[0]["tuned"]


def test_the_source_is_called_from_one_thread(tmp_path):
    threads = set()

    class Recording(FakeJobs):
        def jobs(self, profile):
            threads.add(threading.get_ident())
            return super().jobs(profile)

        def record(self, job_id):
            threads.add(threading.get_ident())
            return super().record(job_id)

    with Server(Recording(), tmp_path / "out", "quick", port=0) as app:
        calls = [threading.Thread(target=request, args=(app, "GET", "/api/record?id=double"))
                 for _ in range(4)]
        for call in calls:
            call.start()
        for call in calls:
            call.join()
        with Server(Recording(), tmp_path / "again", "quick", port=0):
            pass
    assert len(threads) == 1 and threading.get_ident() not in threads
    assert web.on_source_thread(threading.get_ident) in threads


def test_a_point_the_source_cannot_record_is_422_with_its_reason(tmp_path):
    with Server(FakeJobs(records={"double": too_big()}), tmp_path / "out", "quick",
                port=0) as app:
        status, _, body = request(app, "GET", "/api/record?id=double")
        assert status == 422 and "exceed the device's limit" in json.loads(body)["error"]


def test_a_source_that_breaks_is_500_and_the_server_goes_on(tmp_path):
    lines = []
    with Server(FakeJobs(records={"double": RuntimeError("a bug")}), tmp_path / "out",
                "quick", port=0, log=lines.append) as app:
        status, _, body = request(app, "GET", "/api/record?id=double")
        assert status == 500 and "RuntimeError: a bug" in json.loads(body)["error"]
        assert still_serving(app)
    assert any("a bug" in line for line in lines)


# --------------------------------------------------------------------------- posts refused


@pytest.mark.parametrize("token", [None, "", "wrong", 7])
def test_a_post_without_the_token_is_403_and_writes_nothing(served, token):
    payload = {"batch": "b1", "rows": rows_of(served)}
    if token is not None:
        payload["token"] = token
    status, answer = post(served, payload)
    assert status == 403 and "token" in answer["error"]
    assert stored(served) is None and not (served.out / "web").exists()
    assert still_serving(served)


def test_an_oversized_post_is_413_before_its_body_is_read(served):
    reply = raw_exchange(served, b"POST /results HTTP/1.1\r\nHost: 127.0.0.1\r\n"
                                 + f"Content-Length: {MAX_BODY + 1}\r\n\r\n".encode())
    assert reply.startswith("HTTP/1.0 413") and "at most" in reply
    assert stored(served) is None
    status, answer = post(served, None, raw=b"x" * 10)
    assert status == 400
    assert still_serving(served)


def test_a_post_without_a_length_is_refused(served):
    reply = raw_exchange(served, b"POST /results HTTP/1.1\r\nHost: 127.0.0.1\r\n"
                                 b"Transfer-Encoding: chunked\r\n\r\n")
    assert reply.startswith("HTTP/1.0 411")
    assert still_serving(served)


def _bad_rows(app):
    """(what is wrong, rows) pairs: each post must be refused whole."""
    good = rows_of(app)

    def one(**change):
        rows = rows_of(app)
        for key, value in change.items():
            if value is _DROP:
                rows[1].pop(key)
            else:
                rows[1][key] = value
        return rows

    return [
        ("unknown column", one(colour="red")),
        ("unknown experiment", one(experiment="no_such_experiment")),
        ("experiment not a name", one(experiment="../../etc")),
        ("variant of no job", one(variant="quantum")),
        ("stage not the job's", one(stage="density")),
        ("stage not a stage", one(stage="lunch")),
        ("frame for a job without it", one(stage="frame")),
        ("negative ms", one(ms=-1.0)),
        ("zero ms", one(ms=0)),
        ("ms as text", one(ms="fast")),
        ("ms a boolean", one(ms=True)),
        ("empty ms without a note", one(ms="")),
        ("clock unknown", one(clock="sundial")),
        ("N not an integer", one(N=4096.5)),
        ("N past the limit", one(N=1 << 40)),
        ("C negative", one(C=-1)),
        ("S past the limit", one(S=4096)),
        ("S a boolean", one(S=True)),
        ("repeat past the job's repeats", one(repeat=2)),
        ("repeat missing", one(repeat=_DROP)),
        ("device missing", one(device="")),
        ("device on two lines", one(device="Pixel\n7")),
        ("device too long", one(device="x" * 1001)),
        ("note with a control character", one(note="a\x1bb")),
        ("note a spreadsheet formula", one(note='=HYPERLINK("http://x","y")')),
        ("renderer a spreadsheet formula", one(renderer="@SUM(1)")),
        ("another server's commit", one(commit="0123456789")),
        ("run not a run id", one(run="yesterday")),
        ("timestamp not a time", one(timestamp="teatime")),
        ("point of no job", one(point="variant=bitonic N=1")),
        ("another profile", one(profile="full")),
        ("coverage not finite", one(coverage="Infinity")),
        ("a row not an object", [good[0], "row"]),
        ("two experiments in one batch",
         [good[0], {**good[1], "experiment": "frame", "variant": "report",
                    "point": next(j for j in app.jobs if j["id"] == "triangle")["point"],
                    "stage": "render"}]),
    ]


_DROP = object()


def test_malformed_or_invalid_rows_are_400_and_nothing_is_written(served):
    for what, rows in _bad_rows(served):
        status, answer = post(served, {"token": served.token, "batch": "b1", "rows": rows})
        assert status == 400, what
        assert "\n" not in answer["error"] and answer["error"], what
        assert stored(served) is None and stored(served, "frame") is None, what
    for raw in (b"not json", b"[1, 2]", b'{"token": NaN}', b"\xff\xfe", b""):
        assert post(served, None, raw=raw)[0] == 400, raw
    for payload in ({"token": served.token, "batch": "b1", "rows": []},
                    {"token": served.token, "batch": "b1", "rows": {"a": 1}},
                    {"token": served.token, "batch": "../x", "rows": rows_of(served)},
                    {"token": served.token, "rows": rows_of(served)}):
        assert post(served, payload)[0] == 400, payload
    assert stored(served) is None and not (served.out / "web").exists()
    assert still_serving(served)
    status, answer = post(served, {"token": served.token, "batch": "b1",
                                   "rows": rows_of(served)})
    assert status == 200 and answer["stored"] == 2


def test_a_row_without_a_time_needs_its_reason(served):
    row = {**rows_of(served, 1)[0], "ms": "", "note": "not available in WebGL2"}
    status, answer = post(served, {"token": served.token, "batch": "b1", "rows": [row]})
    assert status == 200
    frame = stored(served)
    assert frame["ms"].isna().all() and frame["note"].tolist() == ["not available in WebGL2"]


def test_a_device_label_is_the_only_device_taken(tmp_path):
    with Server(FakeJobs(), tmp_path / "out", "quick", port=0,
                device_label="Pixel 7 (Mali-G710)") as app:
        status, _ = post(app, {"token": app.token, "batch": "b1", "rows": rows_of(app)})
        assert status == 400
        listing = json.loads(request(app, "GET", "/api/jobs")[2])
        assert listing["device_label"] == "Pixel 7 (Mali-G710)"
        rows = rows_of(app, device="Pixel 7 (Mali-G710)")
        assert post(app, {"token": app.token, "batch": "b1", "rows": rows})[0] == 200
        assert stored(app)["device"].tolist() == ["Pixel 7 (Mali-G710)"] * 2


# --------------------------------------------------------------------------- posts stored


def test_rows_are_appended_to_the_experiments_csv(served):
    status, answer = post(served, {"token": served.token, "batch": "b1",
                                   "rows": rows_of(served)})
    assert status == 200 and answer == {"ok": True, "stored": 2, "duplicate": False}
    frame = stored(served)
    assert frame["experiment"].tolist() == ["sorting", "sorting"]
    assert frame["ms"].tolist() == [1.5, 2.5] and frame["N"].tolist() == [N, N]
    assert frame["repeat"].tolist() == [0, 1] and frame["clock"].tolist() == ["wall"] * 2
    assert served.stored_rows == 2 and served.stored_batches == 1


def test_a_retried_batch_is_stored_once_even_by_a_new_server(served, tmp_path):
    payload = {"token": served.token, "batch": "run1.0", "rows": rows_of(served)}
    assert post(served, payload) == (200, {"ok": True, "stored": 2, "duplicate": False})
    assert post(served, payload) == (200, {"ok": True, "stored": 0, "duplicate": True})
    assert len(stored(served)) == 2
    with Server(FakeJobs(), served.out, "quick", port=0) as again:
        assert post(again, {**payload, "token": again.token})[1]["duplicate"] is True
        other = {"token": again.token, "batch": "run1.1", "rows": rows_of(again)}
        assert post(again, other)[1]["stored"] == 2
    assert len(stored(served)) == 4
    assert (served.out / "web" / "batches.txt").read_text().split() == ["run1.0", "run1.1"]


def test_concurrent_posts_lose_nothing_and_do_not_interleave(served):
    posts, per_post = 8, 40
    answers = []

    def send(k):
        rows = []
        for r in range(per_post):
            rows.extend(rows_of(served, 1, run=f"20261216T1200{k:02d}.000000Z-{k:06x}",
                                ms=1000.0 * k + r + 1))
        answers.append(post(served, {"token": served.token, "batch": f"b{k}", "rows": rows}))

    threads = [threading.Thread(target=send, args=(k,)) for k in range(posts)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert sorted(status for status, _ in answers) == [200] * posts
    frame = stored(served)
    assert len(frame) == posts * per_post
    runs = frame["run"].tolist()
    # each post's rows are one unbroken block, in the order it sent them
    blocks = [runs[i] for i in range(len(runs)) if i == 0 or runs[i] != runs[i - 1]]
    assert len(blocks) == posts == len(set(blocks))
    for run in blocks:
        ms = frame.loc[frame["run"] == run, "ms"].tolist()
        assert ms == sorted(ms) and len(ms) == per_post
    assert sorted((served.out / "web" / "batches.txt").read_text().split()) \
        == sorted(f"b{k}" for k in range(posts))


def test_resume_marks_the_points_this_device_measured_completely(tmp_path):
    out = tmp_path / "out"
    with Server(FakeJobs(), out, "quick", port=0) as app:
        assert post(app, {"token": app.token, "batch": "b1", "rows": rows_of(app)})[0] == 200
        # a torn point: one repetition of two
        triangle = next(j for j in app.jobs if j["id"] == "triangle")
        row = {**rows_of(app, 1)[0], **triangle["columns"], "experiment": "frame",
               "variant": "report", "point": triangle["point"], "stage": "render"}
        assert post(app, {"token": app.token, "batch": "b2", "rows": [row]})[0] == 200
    with Server(FakeJobs(), out, "quick", port=0, resume=True) as app:
        done = {j["id"]: j["done"] for j in
                json.loads(request(app, "GET", "/api/jobs?device=SwiftShader")[2])["jobs"]}
        assert done == {"preview": False, "double": True, "compute": False, "triangle": False}
        # the job this device cannot run, once posted with its note, is not posted again
        compute = next(j for j in app.jobs if j["id"] == "compute")
        noted = {**rows_of(app, 1)[0], "variant": "counting", "point": compute["point"],
                 "ms": "", "note": compute["reason"]}
        assert post(app, {"token": app.token, "batch": "b3", "rows": [noted]})[0] == 200
    with Server(FakeJobs(), out, "quick", port=0, resume=True) as app:
        done = {j["id"]: j["done"] for j in
                json.loads(request(app, "GET", "/api/jobs?device=SwiftShader")[2])["jobs"]}
        assert done == {"preview": False, "double": True, "compute": True, "triangle": False}
        other = json.loads(request(app, "GET", "/api/jobs?device=Adreno%20740")[2])["jobs"]
        assert not any(j["done"] for j in other)
    with Server(FakeJobs(), out, "full", port=0, resume=True) as app:  # another profile
        listing = json.loads(request(app, "GET", "/api/jobs?device=SwiftShader")[2])
        assert not any(j["done"] for j in listing["jobs"])
    with Server(FakeJobs(), out, "quick", port=0, resume=True,
                device_label="SwiftShader") as app:  # the label decides, not the page
        jobs = json.loads(request(app, "GET", "/api/jobs?device=other")[2])["jobs"]
        assert [j["id"] for j in jobs if j["done"]] == ["double", "compute"]


def test_the_preview_job_takes_no_rows(served):
    preview = next(j for j in served.jobs if j["id"] == "preview")
    row = {**rows_of(served, 1)[0], "experiment": "frame", "variant": "preview",
           "point": preview["point"], "stage": "render"}
    assert post(served, {"token": served.token, "batch": "b1", "rows": [row]})[0] == 400


# --------------------------------------------------------------------------- set-up errors


def test_a_port_in_use_or_out_of_range_is_one_line(tmp_path):
    with Server(FakeJobs(), tmp_path / "out", "quick", port=0) as app:
        with pytest.raises(InputError, match="cannot listen on 127.0.0.1"):
            Server(FakeJobs(), tmp_path / "out", "quick", port=app.port)
    with pytest.raises(InputError, match="not a port"):
        Server(FakeJobs(), tmp_path / "out", "quick", port=70000)


def test_a_broken_job_list_fails_at_the_start(tmp_path):
    with pytest.raises(TypeError, match="experiment must be a str"):
        Server(FakeJobs([{"id": "x"}]), tmp_path / "out", "quick", port=0)


def test_lan_addresses_and_the_qr_code():
    assert all(not a.startswith("127.") for a in web.lan_addresses())
    code = web.qr_text("http://192.0.2.1:8000/").splitlines()
    assert len(code) > 10 and all(len(line) == len(code[0]) for line in code)


@pytest.mark.parametrize("args, words", [
    (["--port", "-1"], ["--port"]),
    (["--port", "99999"], ["not a port"]),
    (["--out", "/proc/nope"], ["--out"]),
    (["--profile", "huge"], ["--profile"]),
    (["--device-label", "a\tb"], ["--device-label"]),
    (["--headless", "--chromium", "/no/such/chromium"], ["--headless", "no Chromium"]),
    (["--headless", "--chromium", "/bin/true"], ["--headless", "is not Chromium"]),
    (["--device-label", "Pixel 7 "], ["--device-label", "without spaces around"]),
])
def test_serve_bad_input_is_one_line_and_exit_2(tmp_path, args, words):
    result = subprocess.run(serve_argv("FakeJobs", *args), capture_output=True, text=True,
                            timeout=120, cwd=tmp_path)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stderr, result.stderr
    for word in words:
        assert word in lines[0]


def test_serve_says_where_it_listens_and_stops_on_ctrl_c(tmp_path):
    process = subprocess.Popen(serve_argv("FakeJobs", "--port", "0", "--out", str(tmp_path)),
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               cwd=tmp_path)
    try:
        lines = [process.stdout.readline() for _ in range(3)]
        assert "3 jobs of profile default (1 not available in WebGL2" in lines[0]
        url = lines[1].split()[1]
        assert url.startswith("http://127.0.0.1:") and "press Run" in lines[1]
        with urllib.request.urlopen(url, timeout=20) as page:
            assert b'name="fluidbench-token"' in page.read()
        process.send_signal(signal.SIGINT)
        out, err = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate()
    assert process.returncode == 130
    assert "stored 0 rows in 0 batches" in out
    assert len(err.strip().splitlines()) == 1 and "interrupted" in err


def test_a_query_of_too_many_fields_is_a_bad_request(served):
    fields = "&".join(f"k{i}={i}" for i in range(9))
    status, _, body = request(served, "GET", f"/api/jobs?{fields}")
    assert status == 400 and b"more than 8 fields" in body


# --------------------------------------------------------------------------- whose rows


def test_a_request_naming_the_server_by_another_name_is_refused(served):
    """DNS rebinding: a site whose name was made to point at 127.0.0.1 gets neither the page
    (its token) nor the jobs, and cannot post."""
    for host in ("evil.example", f"evil.example:{served.port}", "127.0.0.1.evil.example"):
        status, _, body = request(served, "GET", "/", headers={"Host": host})
        assert status == 403 and served.token.encode() not in body, host
        assert request(served, "GET", "/api/jobs", headers={"Host": host})[0] == 403
    payload = {"token": served.token, "batch": "b1", "rows": rows_of(served)}
    status, _, _ = request(served, "POST", "/results", json.dumps(payload).encode(),
                           {"Host": "evil.example", "Content-Type": "application/json"})
    assert status == 403 and stored(served) is None
    for host in (f"127.0.0.1:{served.port}", f"localhost:{served.port}", "[::1]",
                 "192.168.1.20:8000"):  # an address, as a phone on the network names it
        status, _, body = request(served, "GET", "/", headers={"Host": host})
        assert status == 200 and served.token.encode() in body, host
    reply = raw_exchange(served, b"GET http://evil.example/ HTTP/1.1\r\nHost: 127.0.0.1\r\n"
                                 b"Connection: close\r\n\r\n")
    assert reply.startswith("HTTP/1.0 400") and served.token not in reply


def test_a_browser_cannot_take_the_name_of_the_folders_native_device(tmp_path):
    """A browser on llvmpipe names itself llvmpipe: its rows would be read as the native
    llvmpipe's newest run.  The page is told before it runs, a post is refused, a label
    that clashes is refused at the start."""
    out = tmp_path / "out"
    native = results.csv_path(out, "sorting")
    native.parent.mkdir(parents=True)
    row = {c: "" for c in results.COLUMNS}
    row.update(experiment="sorting", variant="counting", device="llvmpipe",
               renderer="llvmpipe (LLVM 15.0.6, 256 bits)", N=1024, C=8, stage="sort",
               repeat=0, ms=1.0, clock="wall", commit="abc", timestamp="2026-12-16T12:00:00",
               profile="quick", point="p", run="r1")
    results.append(native, [row])
    with Server(FakeJobs(), out, "quick", port=0) as app:
        status, _, body = request(app, "GET", "/api/jobs?device=llvmpipe")
        assert status == 409 and "--device-label" in json.loads(body)["error"]
        assert request(app, "GET", "/api/jobs?device=SwiftShader")[0] == 200
        status, answer = post(app, {"token": app.token, "batch": "b1",
                                    "rows": rows_of(app, device="llvmpipe")})
        assert status == 409 and "already names the native rows" in answer["error"]
        assert len(stored(app)) == 1  # the native row alone
    with pytest.raises(InputError, match="already names native rows"):
        Server(FakeJobs(), out, "quick", port=0, device_label="llvmpipe")
    with Server(FakeJobs(), out, "quick", port=0, device_label="llvmpipe (WebGL2)") as app:
        rows = rows_of(app, device="llvmpipe (WebGL2)")
        assert post(app, {"token": app.token, "batch": "b1", "rows": rows})[0] == 200


def test_a_row_cannot_claim_sizes_its_job_does_not_measure(served):
    for column, value in (("N", N + 1), ("C", 99)):
        status, answer = post(served, {"token": served.token, "batch": "b1",
                                       "rows": rows_of(served, **{column: value})})
        assert status == 400 and f"{column} = {value}" in answer["error"], answer
    assert stored(served) is None
