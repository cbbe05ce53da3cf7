"""Progress off a terminal: plain lines, at 10 % marks, at most one per 10 s."""

import io

from fluidbench import progress
from fluidbench.cli import main
from fluidbench.progress import Progress


class Clock:
    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


def test_a_log_gets_a_plain_line_at_a_ten_percent_mark_at_most_every_ten_seconds():
    clock, stream = Clock(), io.StringIO()
    with Progress(100, "drop", stream=stream, terminal=False, clock=clock) as bar:
        for _ in range(100):
            clock.now += 0.5  # 50 s in all: 5 s per 10 %
            bar.update(1)
    lines = stream.getvalue().splitlines()
    assert "\r" not in stream.getvalue()
    assert [line.split(":")[1].split("%")[0].strip() for line in lines] == ["20", "40", "60",
                                                                           "80", "100"]
    assert lines[0] == "drop: 20 % (20/100 steps), 10 s, about 40 s left"


def test_a_short_run_writes_no_progress_line():
    clock, stream = Clock(), io.StringIO()
    with Progress(10, "drop", stream=stream, terminal=False, clock=clock) as bar:
        for _ in range(10):
            clock.now += 0.9
            bar.update(1)
    assert stream.getvalue() == ""


def test_a_terminal_gets_the_bar_and_no_lines():
    stream = io.StringIO()
    with Progress(10, "drop", stream=stream, terminal=True) as bar:
        bar.update(10)
    assert "\r" in stream.getvalue() and "about" not in stream.getvalue()


def test_run_reports_progress_off_a_terminal(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(progress, "LINE_EVERY_S", 0.0)
    assert main(["run", "sorting", "--quick", "--set", "N=1024,2048", "--out",
                 str(tmp_path)]) == 0
    err = capsys.readouterr().err
    assert "sorting: 100 % (8/8 points, variant=" in err  # 4 variants, 2 sizes
    assert "\r" not in err


def test_simulate_reports_progress_off_a_terminal(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(progress, "LINE_EVERY_S", 0.0)
    assert main(["simulate", "column", "--steps", "10", "--out", str(tmp_path / "s")]) == 0
    lines = [line for line in capsys.readouterr().err.splitlines() if "steps)" in line]
    assert len(lines) == 10 and lines[-1].startswith("column: 100 % (10/10 steps), ")
