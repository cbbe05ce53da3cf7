"""Rows are never deleted, summed or mislabelled by accident: runs append, the reader takes
each point's newest run (or pools them when asked), labels round-trip, writes are whole."""

import itertools
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from fluidbench.bench import catalog, experiment, harness, report, results, verdicts, workloads
from fluidbench.cli import main
from fluidbench.errors import InputError


class Constant:
    """A workload whose every repetition reads ``ms`` (per-run constants make sums visible)."""

    def __init__(self, params, ms):
        self.params, self.ms = params, ms

    def setup(self):
        pass

    def run(self):
        return {"sort": self.ms}

    def info(self):
        return {"N": self.params["N"], "C": self.params["C"]}

    def close(self):
        pass


@pytest.fixture
def constant(monkeypatch):
    """An experiment 'constant' whose times are set per run through ``times``."""
    times = {"ms": 1.0}
    family = workloads.Family("constant", "test", {"N": workloads._N, "C": workloads._C},
                              ("sort",), lambda p: p["N"], "fixed")
    family.variants["fixed"] = lambda p: Constant(p, times["ms"])
    monkeypatch.setitem(catalog.FAMILIES, "constant", family)
    raw = {"name": "constant", "title": "t", "claim": "c", "workload": "constant",
           "stages": ["sort"], "parameters": {"C": 8},
           "profiles": {p: {"sweep": {"N": [16, 32]}, "warmup": 0, "repeats": 3}
                        for p in ("quick", "default")},
           "figure": {"x": "N", "y": "sort"}}
    return experiment.parse(raw, "<test>"), times


def medians(rows):
    table = verdicts.summary(rows, "sort", ["N"])
    return dict(zip(table["N"], table["median"], strict=True))


def test_a_rerun_appends_and_the_newest_run_is_read(constant, tmp_path, ctx):
    exp, times = constant
    times["ms"] = 1.817
    path = harness.run(exp, "quick", tmp_path / "a", device="llvmpipe").path
    times["ms"] = 1.9
    other = harness.run(exp, "quick", tmp_path / "b", device="llvmpipe").path
    rows = results.read([path, other])
    assert len(rows) == 12 and rows["run"].nunique() == 2
    # two machines of one name merged: each point's newest run, never the two summed
    assert medians(results.newest_runs(rows)) == {16: 1.9, 32: 1.9}
    assert medians(rows) == {16: pytest.approx(1.8585), 32: pytest.approx(1.8585)}
    # the same file given twice counts once
    assert len(results.read([path, path, tmp_path / "a" / "data" / ".." / "data" /
                             "constant.csv"])) == 6


def test_report_of_two_runs_shows_the_newest_or_pools(constant, tmp_path, ctx, monkeypatch):
    exp, times = constant
    monkeypatch.setattr(report.experiments, "load_all", lambda: [exp])
    for ms in (1.817, 1.9):
        times["ms"] = ms
        path = harness.run(exp, "quick", tmp_path, device="llvmpipe").path
    assert len(results.read([path])) == 12  # the first run's rows are kept
    report.build([path], tmp_path / "r")
    table = (tmp_path / "r" / "tables" / "constant.md").read_text()
    assert "| 1.9 |" in table and "3.717" not in table and "3.8" not in table
    report.build([path], tmp_path / "p", pool=True)
    pooled = (tmp_path / "p" / "tables" / "constant.md").read_text()
    assert "| 1.858 |" in pooled and "| 6 |" in pooled


def test_devices_are_compared_where_both_measured_a_point(constant, tmp_path, ctx,
                                                          monkeypatch):
    """A phone's rows (3x slower here) beside the native ones: each stage's time on each,
    the ratio to the device with the most rows, per point and per stage; a point only one
    device measured is not compared."""
    exp, times = constant
    monkeypatch.setattr(report.experiments, "load_all", lambda: [exp])
    path = harness.run(exp, "quick", tmp_path, device="llvmpipe").path
    harness.run(exp, "quick", tmp_path, device="llvmpipe", overrides={"N": [64]})
    times["ms"] = 3.0
    harness.run(exp, "quick", tmp_path, device="Mali-G710")
    report.build([path], tmp_path / "r")
    text = (tmp_path / "r" / "REPORT.md").read_text()
    assert "## The same stages on several devices" in text
    assert "| constant | fixed | sort | x3 (x3 .. x3, 2 points) |" in text
    table = (tmp_path / "r" / "tables" / "devices.md").read_text()
    assert "| experiment | variant | stage | N | C | llvmpipe ms | Mali-G710 ms | " \
           "Mali-G710 / llvmpipe |" in table
    assert "| constant | fixed | sort | 16 | 8 | 1 | 3 | x3 |" in table
    assert "| 64 |" not in table


def test_one_device_has_no_comparison(constant, tmp_path, ctx, monkeypatch):
    exp, _ = constant
    monkeypatch.setattr(report.experiments, "load_all", lambda: [exp])
    path = harness.run(exp, "quick", tmp_path, device="llvmpipe").path
    report.build([path], tmp_path / "r")
    assert "several devices" not in (tmp_path / "r" / "REPORT.md").read_text()


@pytest.mark.parametrize("label", ["NA", "None", "null", "nan", "N/A", "#N/A", "NULL", "n/a",
                                   "-nan", ""])
def test_device_labels_round_trip(constant, tmp_path, ctx, label):
    exp, _ = constant
    if label == "":
        return  # an empty label is the renderer's name; tested by the default device
    path = harness.run(exp, "quick", tmp_path, device=label).path
    rows = results.read([path])
    assert set(rows["device"]) == {label}
    again = harness.run(exp, "quick", tmp_path, device=label, resume=True)
    assert len(again.skipped) == 2 and not again.measured
    assert len(results.read([path])) == 6


def test_resume_matches_the_profile_and_needs_a_time(constant, tmp_path, ctx):
    exp, _ = constant
    path = harness.run(exp, "quick", tmp_path, device="d").path
    again = harness.run(exp, "default", tmp_path, device="d", resume=True)
    assert len(again.measured) == 2 and not again.skipped  # quick rows are not default's
    # a point whose rows have no time (it diverged) is measured again
    frame = pd.read_csv(path, dtype=str, keep_default_na=False)
    frame.loc[frame["point"].str.contains("N=16") & (frame["profile"] == "default"),
              "ms"] = ""
    frame.to_csv(path, index=False)
    third = harness.run(exp, "default", tmp_path, device="d", resume=True)
    assert third.measured == ["variant=fixed N=16 C=8"] and len(third.skipped) == 1


def interrupt_the_second_point(monkeypatch):
    """Ctrl-C as the harness starts measuring a sweep's second point."""
    calls = itertools.count()
    measure = harness.measure_point

    def interrupted(*args, **kwargs):
        if next(calls) == 1:
            raise KeyboardInterrupt
        return measure(*args, **kwargs)

    monkeypatch.setattr(harness, "measure_point", interrupted)


def test_an_interrupted_rerun_keeps_every_earlier_row(constant, tmp_path, ctx, monkeypatch):
    exp, _ = constant
    path = harness.run(exp, "quick", tmp_path, device="d").path
    before = path.read_bytes()
    interrupt_the_second_point(monkeypatch)
    with pytest.raises(KeyboardInterrupt):
        harness.run(exp, "quick", tmp_path, device="d")
    after = path.read_bytes()
    assert after.startswith(before) and len(results.read([path])) == 6 + 3


def test_the_readme_command_keeps_the_committed_rows(tmp_path, capsys, ctx):
    import shutil

    shutil.copytree("reports/data", tmp_path / "data")
    before = results.read([tmp_path / "data" / "sorting.csv"])
    assert main(["run", "sorting", "--profile", "quick", "--variants", "bitonic", "--out",
                 str(tmp_path)]) == 0
    after = results.read([tmp_path / "data" / "sorting.csv"])
    assert len(after) == len(before) + 2 * 3
    pd.testing.assert_frame_equal(after.iloc[:len(before)][["device", "point", "ms"]],
                                  before[["device", "point", "ms"]])


def test_replace_drops_only_this_devices_points(constant, tmp_path, ctx):
    exp, _ = constant
    harness.run(exp, "quick", tmp_path, device="a")
    harness.run(exp, "quick", tmp_path, device="b")
    path = harness.run(exp, "quick", tmp_path, device="a", replace=True,
                       overrides={"N": [16]}).path
    rows = results.read([path])
    assert (rows["device"] == "b").sum() == 6
    a = rows[rows["device"] == "a"]
    assert len(a) == 6 and a.loc[a["N"] == 16, "run"].nunique() == 1


def test_an_interrupted_replace_keeps_the_points_it_had_not_measured_again(constant, tmp_path,
                                                                           ctx, monkeypatch):
    exp, times = constant
    path = harness.run(exp, "quick", tmp_path, device="d").path
    interrupt_the_second_point(monkeypatch)
    times["ms"] = 5.0
    with pytest.raises(KeyboardInterrupt):
        harness.run(exp, "quick", tmp_path, device="d", replace=True)
    rows = results.read([path])
    # the first point measured again replaced its rows; the second kept its old ones
    assert medians(rows) == {16: 5.0, 32: 1.0} and len(rows) == 6


ROW = {"experiment": "sorting", "variant": "bitonic", "device": "d", "stage": "sort",
       "repeat": "0", "ms": "2.5", "point": "p"}


def csv_text(*rows, header=results.COLUMNS):
    return "".join(",".join(r) + "\n" for r in [header, *rows])


def row_cells(**changes):
    return [str({**ROW, **changes}.get(c, "")) for c in results.COLUMNS]


@pytest.mark.parametrize("text, words", [
    # a note with a newline in it, and a blank line, before the bad cell: its true line
    (csv_text(row_cells(note='"two\nlines"'), [], row_cells(ms="-1")),
     "line 5, column ms: '-1' is not a time in ms > 0"),
    (csv_text(row_cells(N=str(2**60))), f"line 2, column N: '{2**60}' is not an integer 0 .. "),
    (csv_text(row_cells() + ["extra"]), "line 2: not a results CSV (52 fields, the header"),
    (csv_text(row_cells())[:-1] + "x" * 200_000, "line 2, column fronts: 'xxxx"),
])
def test_bad_files_name_the_line(tmp_path, text, words):
    path = tmp_path / "x.csv"
    path.write_text(text.replace("52 fields", f"{len(results.COLUMNS) + 1} fields"))
    words = words.replace("52 fields", f"{len(results.COLUMNS) + 1} fields")
    with pytest.raises(InputError) as err:
        results.read([path])
    assert words in str(err.value)
    if "extra" in text:  # nor does an append guess: the file is left as it was
        with pytest.raises(InputError, match="line 2: .* fields, the header has"):
            results.append(path, [ROW])
        assert path.read_text() == text


def test_a_complete_last_row_without_its_newline_is_kept_by_readers_and_appenders(tmp_path):
    path = tmp_path / "x.csv"
    path.write_text("\ufeff" + csv_text(row_cells())[:-1])  # a BOM, and no final newline
    assert results.read([path])["ms"].tolist() == [2.5]
    results.append(path, [{**ROW, "ms": 3.5}])
    assert results.read([path])["ms"].tolist() == [2.5, 3.5]


def test_an_older_files_rows_are_brought_to_the_new_columns(tmp_path):
    path = tmp_path / "old.csv"
    old = [c for c in results.COLUMNS if c != "run"]
    path.write_text(",".join(old) + "\n" + ",".join(
        {"experiment": "sorting", "variant": "bitonic", "device": "d", "stage": "sort",
         "repeat": "0", "ms": "2.5", "point": "p"}.get(c, "") for c in old) + "\n")
    results.append(path, [{"experiment": "sorting", "variant": "bitonic", "device": "d",
                           "stage": "sort", "repeat": 0, "ms": 3.5, "point": "p",
                           "run": results.new_run_id()}])
    rows = results.read([path])
    assert list(rows["ms"]) == [2.5, 3.5]
    assert results.newest_runs(rows)["ms"].tolist() == [3.5]


def test_nothing_not_finite_is_written(tmp_path):
    path = tmp_path / "x.csv"
    results.append(path, [{"experiment": "e", "variant": "v", "device": "d", "stage": "sort",
                           "repeat": 0, "ms": float("nan"), "point": "p",
                           "mesh_distance": float("inf")}])
    text = path.read_text()
    assert "nan" not in text and "inf" not in text
    row = results.read([path]).iloc[0]
    assert pd.isna(row["ms"]) and "not finite: mesh_distance" in row["note"]


def test_two_processes_appending_at_once_lose_nothing(tmp_path):
    path = tmp_path / "data" / "x.csv"
    code = ("import sys; from pathlib import Path; from fluidbench.bench import results\n"
            "for k in range(40):\n"
            "    results.append(Path(sys.argv[1]), [{'experiment': 'e', 'variant': sys.argv[2],"
            " 'device': 'd', 'stage': 'sort', 'repeat': k, 'ms': 1.0 + k, 'point': 'p'}] * 3)\n")
    procs = [subprocess.Popen([sys.executable, "-c", code, str(path), name])
             for name in ("a", "b", "c")]
    assert [p.wait(timeout=120) for p in procs] == [0, 0, 0]
    rows = results.read([path])
    assert len(pd.read_csv(path)) == 3 * 40 * 3
    assert sorted(rows["variant"].unique()) == ["a", "b", "c"]
    assert np.all(rows.groupby("variant")["repeat"].nunique() == 40)


def test_a_frame_point_a_device_could_not_run_has_no_bar():
    from fluidbench.bench import plots

    timed = [{"device": "a", "variant": "report", "point": "p1", "stage": stage, "ms": ms,
              "N": 16000, "S": 64} for stage, ms in (("sort", 2.0), ("mesh", 3.0))]
    untimed = [{"device": "b", "variant": "best", "point": "p1", "stage": stage,
                "ms": float("nan"), "N": 16000, "S": 64, "note": "not available in WebGL2"}
               for stage in ("sort", "mesh")]  # a row per stage, each without a time
    table = plots.frame_breakdown(pd.DataFrame(timed + untimed))
    assert list(zip(table["device"], table["variant"], strict=True)) == [("a", "report")]
    assert table.loc[0, "sort"] == 2.0 and table.loc[0, "mesh"] == 3.0


def test_points_a_device_has_no_time_for_are_listed_with_their_reason(tmp_path):
    from fluidbench.bench.report import Context, unmeasured_section

    def row(device, variant, point, ms, note=""):
        return {"experiment": "sorting", "device": device, "variant": variant, "point": point,
                "stage": "sort", "ms": ms, "note": note}

    rows = pd.DataFrame([
        row("native", "counting", "p1", 1.0),
        row("browser", "counting", "p1", float("nan"), "not available in WebGL2: compute"),
        row("browser", "counting", "p2", float("nan"), "not available in WebGL2: compute"),
        row("browser", "bitonic", "p3", float("nan"), "past this profile's browser cap"),
        # a point with a time and a row without one (a stage it lacks) is measured
        row("browser", "bitonic", "p4", 2.0), row("browser", "bitonic", "p4", float("nan"))])
    ctx = Context(rows, {"sorting": experiment.load("sorting")}, tmp_path)
    text = unmeasured_section(ctx)
    lines = [line for line in text.splitlines() if line.startswith("| browser")]
    assert lines == [
        "| browser | sorting | bitonic | 1 | past this profile's browser cap |",
        "| browser | sorting | counting | 2 | not available in WebGL2: compute |"]
    assert unmeasured_section(Context(rows[rows["ms"].notna()], ctx.experiments,
                                      tmp_path)) is None
