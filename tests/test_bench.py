"""The benchmark harness: statistics, sweeps (resume, shards), CSV schema, figures, verdicts, CLI.

Timing is never asserted; what is checked is that the numbers are bookkept correctly."""

import csv
import importlib.util
import itertools
import re

import numpy as np
import pandas as pd
import pytest

from fluidbench.bench import (
    catalog,
    experiment,
    harness,
    report,
    results,
    stats,
    verdicts,
    workloads,
)
from fluidbench.cli import main
from fluidbench.errors import InputError


class Synthetic:
    """A workload whose timer reads a given sequence: checks the harness's bookkeeping."""

    calls: list[str] = []

    def __init__(self, params, sequence):
        self.params, self.sequence = params, iter(sequence)

    def setup(self):
        Synthetic.calls.append("setup")

    def run(self):
        Synthetic.calls.append("run")
        ms = next(self.sequence)
        return {"sort": ms, "index": ms / 10}

    def info(self):
        return {"N": self.params["N"], "C": self.params["C"]}

    def close(self):
        Synthetic.calls.append("close")


@pytest.fixture
def synthetic(monkeypatch, rng):
    """A registered family 'synthetic' and an experiment over it with 6 points."""
    family = workloads.Family("synthetic", "test", {"N": workloads._N, "C": workloads._C},
                              ("sort", "index"), lambda p: p["N"], "fake")
    values = rng.uniform(1, 100, 10_000)
    counter = itertools.count()
    family.variants["fake"] = lambda p: Synthetic(p, (values[next(counter) % len(values)]
                                                      for _ in itertools.count()))
    family.variants["other"] = family.variants["fake"]
    monkeypatch.setitem(catalog.FAMILIES, "synthetic", family)
    raw = {"name": "synthetic", "title": "t", "claim": "c", "workload": "synthetic",
           "stages": ["sort", "index"], "parameters": {"C": 8},
           "profiles": {"quick": {"sweep": {"N": [16, 32, 64, 128, 256, 512]}, "warmup": 1,
                                  "repeats": 3}},
           "figure": {"x": "N", "y": "sort"},
           "checks": [{"rule": "grows", "x": "N", "y": "sort"}]}
    return experiment.parse(raw, "<test>")


def keys_of(path):
    frame = pd.read_csv(path)
    return list(zip(frame["device"], frame["point"], frame["repeat"], frame["stage"],
                    strict=True))


# --------------------------------------------------------------------------- statistics


def test_summarize_matches_order_statistics(rng):
    samples = rng.uniform(0.1, 50.0, int(rng.integers(1, 40)))
    got = stats.summarize(samples)
    assert got.median == pytest.approx(np.median(samples))
    assert got.q1 == pytest.approx(np.percentile(samples, 25))
    assert got.iqr == pytest.approx(np.percentile(samples, 75) - np.percentile(samples, 25))
    assert got.n == len(samples)
    assert stats.summarize([3.0, 1.0, 2.0, 100.0]).median == 2.5
    with pytest.raises(ValueError):
        stats.summarize([])


def test_measure_discards_warmups_and_sets_up_every_run(rng):
    warm = list(rng.uniform(1000, 2000, 2))  # compile-time outliers: must not be kept
    kept = list(rng.uniform(1, 10, 5))
    Synthetic.calls = []
    samples = harness.measure(Synthetic({"N": 1, "C": 1}, warm + kept), warmup=2, repeats=5)
    assert [s["sort"] for s in samples] == kept
    assert Synthetic.calls == ["setup", "run"] * 7
    with pytest.raises(InputError):
        harness.measure(Synthetic({}, []), warmup=0, repeats=0)


def test_summary_sums_stages_per_repetition():
    rows = pd.DataFrame({"device": "d", "variant": "v", "point": "p", "N": 1,
                         "repeat": [0, 0, 1, 1, 2, 2],
                         "stage": ["density", "force"] * 3,
                         "ms": [1.0, 10.0, 2.0, 20.0, 3.0, 30.0]})
    table = verdicts.summary(rows, "density+force", ["N"])
    assert table["median"].item() == 22.0
    assert table["q1"].item() == pytest.approx(16.5) and table["q3"].item() == pytest.approx(27.5)


# --------------------------------------------------------------------------- sweeps


def test_sweep_writes_schema_rows(synthetic, tmp_path, ctx):
    result = harness.run(synthetic, "quick", tmp_path)
    with result.path.open() as f:
        reader = csv.reader(f)
        assert tuple(next(reader)) == results.COLUMNS
    frame = pd.read_csv(result.path)
    assert len(frame) == 6 * 3 * 2  # points x repetitions x stages
    assert set(frame["stage"]) == {"sort", "index"}
    assert (frame["ms"] > 0).all() and set(frame["repeat"]) == {0, 1, 2}
    assert set(frame["N"]) == {16, 32, 64, 128, 256, 512} and set(frame["C"]) == {8}
    assert frame["device"].nunique() == 1 and frame["renderer"].notna().all()


def test_interrupted_sweep_resumes_without_repeating_rows(synthetic, tmp_path, monkeypatch,
                                                          ctx):
    measure_point = harness.measure_point
    done = []

    def interrupted(*args, **kwargs):
        if len(done) == 4:
            raise KeyboardInterrupt
        done.append(1)
        return measure_point(*args, **kwargs)

    monkeypatch.setattr(harness, "measure_point", interrupted)
    with pytest.raises(KeyboardInterrupt):
        harness.run(synthetic, "quick", tmp_path, device="dev")
    path = results.csv_path(tmp_path, "synthetic")
    assert len(set(p for _, p, _, _ in keys_of(path))) == 4  # finished points were kept
    monkeypatch.setattr(harness, "measure_point", measure_point)
    result = harness.run(synthetic, "quick", tmp_path, device="dev", resume=True)
    assert len(result.skipped) == 4 and len(result.measured) == 2
    keys = keys_of(path)
    assert len(keys) == len(set(keys)) == 6 * 3 * 2


def test_killed_mid_write_resumes_the_torn_point(synthetic, tmp_path, ctx):
    path = harness.run(synthetic, "quick", tmp_path, device="dev").path
    text = path.read_bytes()
    lines = text.splitlines(keepends=True)
    path.write_bytes(b"".join(lines[:-2]) + lines[-2][: len(lines[-2]) // 2])  # torn last point
    result = harness.run(synthetic, "quick", tmp_path, device="dev", resume=True)
    assert len(result.measured) == 1 and len(result.skipped) == 5
    # the torn point's whole rows stay, as every row does; its newest run is the complete one
    keys = [tuple(k) for k in results.newest_runs(results.read([path]))[
        ["device", "point", "repeat", "stage"]].itertuples(index=False)]
    assert len(keys) == len(set(keys)) == 6 * 3 * 2
    assert len(results.read([path])) == (len(lines) - 3) + 6  # 34 whole old rows, 6 new


def test_two_shards_equal_the_unsharded_sweep(synthetic, tmp_path, ctx):
    whole = harness.run(synthetic, "quick", tmp_path / "all", device="dev")
    parts = [harness.run(synthetic, "quick", tmp_path / f"s{k}", device="dev", shard=(k, 2))
             for k in range(2)]
    assert not set(parts[0].measured) & set(parts[1].measured)
    merged = keys_of(parts[0].path) + keys_of(parts[1].path)
    assert sorted(merged) == sorted(keys_of(whole.path))
    assert len(results.read([p.path for p in parts])) == len(merged)


def test_rerun_adds_a_run_and_replace_drops_only_the_points_measured(synthetic, tmp_path, ctx):
    harness.run(synthetic, "quick", tmp_path, device="a")
    harness.run(synthetic, "quick", tmp_path, device="b")
    path = harness.run(synthetic, "quick", tmp_path, device="a", overrides={"N": [16, 32]}).path
    frame = results.read([path])
    assert (frame["device"] == "b").sum() == 36 and (frame["device"] == "a").sum() == 36 + 12
    assert frame.loc[frame["device"] == "a", "run"].nunique() == 2
    newest = results.newest_runs(frame)
    assert (newest["device"] == "a").sum() == 36  # two points from the new run, four older
    assert newest.loc[newest["device"] == "a", "run"].nunique() == 2
    harness.run(synthetic, "quick", tmp_path, device="a", overrides={"N": [16, 32]},
                replace=True)
    frame = results.read([path])
    assert (frame["device"] == "b").sum() == 36 and (frame["device"] == "a").sum() == 36
    assert frame.loc[frame["device"] == "a", "run"].nunique() == 2


def test_points_sets_and_variants(synthetic):
    points = synthetic.points("quick", {"N": [2, 3], "C": 4}, ["fake", "other"])
    assert [(p.variant, p.values["N"]) for p in points] == [
        ("fake", 2), ("other", 2), ("fake", 3), ("other", 3)]
    assert all(p.values["C"] == 4 for p in points)
    assert len({p.key for p in points}) == 4
    with pytest.raises(InputError, match="not a parameter"):
        synthetic.points("quick", {"S": 3})
    with pytest.raises(InputError, match="not a variant"):
        synthetic.points("quick", None, ["nope"])
    with pytest.raises(InputError, match="out of range"):
        synthetic.points("quick", {"N": 0})
    with pytest.raises(InputError, match="profile"):
        synthetic.points("full")
    assert experiment.parse_set(["N=1,2", "scene=drop", "C=3"]) == {
        "N": [1, 2], "scene": "drop", "C": 3}


def test_also_sweeps_add_points_the_product_lacks():
    """An ``also`` sweep replaces the axes it names, keeps the others, repeats no point of
    the product, and takes --set like the product does."""
    raw = {"name": "synthetic", "title": "t", "claim": "c", "workload": "synthetic",
           "stages": ["sort"], "parameters": {"C": 8},
           "profiles": {"quick": {"sweep": {"N": [16, 32], "C": [4, 8]},
                                  "also": [{"N": 1024, "C": 8}, {"N": 32}]}},
           "figure": {"x": "N", "y": "sort"}}
    family = workloads.Family("synthetic", "test", {"N": workloads._N, "C": workloads._C},
                              ("sort",), lambda p: p["N"], "fake")
    family.variants["fake"] = lambda p: None
    with pytest.MonkeyPatch.context() as mp:
        mp.setitem(catalog.FAMILIES, "synthetic", family)
        exp = experiment.parse(raw, "<test>")
        got = [(p.values["N"], p.values["C"]) for p in exp.points("quick")]
        assert got == [(16, 4), (16, 8), (32, 4), (32, 8), (1024, 8)]
        assert [(p.values["N"], p.values["C"]) for p in exp.points("quick", {"C": 2})] == [
            (16, 2), (32, 2), (1024, 2)]
        bad = {**raw, "profiles": {"quick": {"sweep": {"N": [16]}, "also": [{"S": 3}]}}}
        with pytest.raises(InputError, match="also.0..S is not a parameter"):
            experiment.parse(bad, "<test>")
        bad = {**raw, "profiles": {"quick": {"sweep": {"N": [16]}, "also": {"N": 3}}}}
        with pytest.raises(InputError, match="also must be an array of tables"):
            experiment.parse(bad, "<test>")


def test_incremental_sort_default_profile_has_the_targets_point():
    exp = experiment.load("incremental_sort")
    points = exp.points("default")
    target = [p for p in points if p.values["N"] == 256000]
    assert {p.variant for p in target} == set(exp.variants)
    assert all(p.values["scene"] == "dam-break" and p.values["dt_scale"] == 1.0
               for p in target)


@pytest.mark.parametrize("text", ["2/2", "a/b", "1", "-1/3", "0/0"])
def test_bad_shard(text):
    with pytest.raises(InputError, match="--shard"):
        harness.parse_shard(text)


# --------------------------------------------------------------------------- verdicts


def rows_for(exp, medians, variant=None):
    records = []
    for (n, ms), r in itertools.product(medians.items(), range(3)):
        records.append({"experiment": exp.name, "variant": variant or exp.variants[0],
                        "device": "d", "point": f"variant={variant} N={n}", "N": n, "C": 8,
                        "S": np.nan, "coverage": np.nan, "repeat": r, "stage": "sort",
                        "ms": ms * (1 + 0.01 * r)})
    return pd.DataFrame(records)


def test_trend_verdicts_follow_the_data(synthetic):
    sizes = [16, 32, 64, 128]
    growing = rows_for(synthetic, dict(zip(sizes, [1, 2, 4, 8], strict=True)))
    flat = rows_for(synthetic, dict(zip(sizes, [5, 4, 5, 4], strict=True)))
    falling = rows_for(synthetic, dict(zip(sizes, [8, 4, 2, 1], strict=True)))
    assert verdicts.judge(synthetic, growing)[0].verdict == "reproduced"
    assert verdicts.judge(synthetic, flat)[0].verdict == "not reproduced"
    assert verdicts.judge(synthetic, falling)[0].verdict == "not reproduced"
    check = verdicts.judge(synthetic, growing)[0].checks[0]
    assert "N=16" in check.detail and "N=128" in check.detail


def test_faster_and_scaling_rules(synthetic):
    a = rows_for(synthetic, {16: 1.0, 64: 2.0, 256: 4.0}, "fake")
    b = rows_for(synthetic, {16: 2.0, 64: 8.0, 256: 32.0}, "other")
    both = pd.concat([a, b])
    spec = {"variant": "fake", "than": "other", "x": "N", "y": "sort"}
    assert verdicts.faster(synthetic, both, both, spec).status == verdicts.HOLDS
    assert verdicts.scales_better(synthetic, both, both, spec).status == verdicts.HOLDS
    swapped = {**spec, "variant": "other", "than": "fake"}
    assert verdicts.faster(synthetic, both, both, swapped).status == verdicts.FAILS
    assert verdicts.scales_better(synthetic, both, both, swapped).status == verdicts.FAILS
    assert verdicts.faster(synthetic, a, a, spec).status == verdicts.UNMEASURED


# --------------------------------------------------------------------------- experiments



def _not_installed_here(note: str) -> bool:
    """Whether ``note`` says a peer's package is not installed, and it truly is not here (a
    machine without the ``peers`` extra, as CI's); a note naming a package that is
    installed is a failure like any other."""
    named = re.search(r": ([A-Za-z_][\w.]*) is not installed", note)
    return bool(named) and importlib.util.find_spec(named.group(1)) is None


@pytest.mark.parametrize("name", experiment.names())
def test_experiment_end_to_end_at_tiny_size(name, reproduced, tmp_path):
    done, out = reproduced
    assert done.returncode == 0, done.stderr
    exp = experiment.load(name)
    path = results.csv_path(out, name)
    frame = results.read([path])
    assert tuple(frame.columns) == results.COLUMNS
    frame = frame[frame["device"] == "test-device"]  # the browser's rows are other tests'
    notes = frame["note"].fillna("")
    skipped = notes.map(_not_installed_here)  # a peer's row where its extra is missing
    assert notes[~skipped].eq("").all()  # no point failed
    assert frame.loc[skipped, "ms"].isna().all()  # a skipped peer times nothing
    assert set(frame["stage"]) == set(exp.stages)
    points = exp.points("quick")
    assert len(frame) == len(points) * exp.profiles["quick"].repeats * len(exp.stages)
    assert (frame.loc[~skipped, "ms"] > 0).all() and frame["N"].notna().all()
    written = report.plot([path], tmp_path)
    assert (tmp_path / "figures" / f"{exp.name}.png").stat().st_size > 1000
    assert (tmp_path / "figures" / f"{exp.name}.svg").exists()
    assert (tmp_path / "tables" / f"{exp.name}.md") in written


def test_every_experiment_has_three_profiles_and_valid_checks():
    for exp in experiment.load_all():
        assert set(exp.profiles) == set(experiment.PROFILES), exp.name
        assert exp.points("default") and exp.points("full")


# --------------------------------------------------------------------------- CLI


@pytest.mark.parametrize("argv, message", [
    (["run", "nope"], "unknown experiment"),
    (["run", "sorting", "--set", "Q=1"], "not a parameter"),
    (["run", "sorting", "--set", "N=abc"], "must be an integer"),
    (["run", "sorting", "--variants", "nope"], "not a variant"),
    (["run", "sorting", "--shard", "5/2"], "--shard"),
    (["run", "sorting", "--profile", "huge"], "invalid choice"),
    (["run", "sorting", "--profile", "full", "--quick"], "--quick: not allowed with"),
    (["reproduce", "--quick", "--full"], "--full: not allowed with argument --quick"),
    (["plot", "missing.csv"], "no such results CSV"),
])
def test_cli_errors_exit_2(argv, message, capsys, tmp_path):
    with pytest.raises(SystemExit) as exit_info:
        raise SystemExit(main([*argv, "--out", str(tmp_path)]))
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and err.count("\n") == 1


def test_cli_list(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    for name in experiment.names():
        assert name in out
    assert "dam-break" in out


def test_reproduce_quick(reproduced):
    """Every experiment natively, then the browser's in this machine's headless Chromium
    where it has one: one report of both devices."""
    from fluidbench.web import headless

    done, out = reproduced
    assert done.returncode == 0, done.stderr
    text = (out / "REPORT.md").read_text()
    for exp in experiment.load_all():
        assert (out / "data" / f"{exp.name}.csv").exists()
        assert f"`{exp.name}`" in text
    assert "test-device" in text
    # a verdict cell of the summary table (the rules' prose names every verdict too)
    assert re.search(r"\| \*\*(reproduced|not reproduced|partly|not measured)\*\* \|", text)
    assert (out / "tuned.toml").exists()  # best was tuned first, and the tuning kept
    why = headless.unavailable()
    if why is None:
        rows = results.read_one(results.csv_path(out, "sorting"))
        assert set(rows["device"]) == {"test-device", "SwiftShader"}
        assert "SwiftShader" in text and "stored" in done.stdout
        assert "## Points without a time" in text and "not available in WebGL2" in text
        # the page's own tuning, and its best running the combination it found fastest
        tuning = text[text.index("### A browser's own tuning"):]
        assert re.search(r"\| SwiftShader \| quick \| \w+(\+\w+)+ \| .* \| fastest, best ran it \|",
                         tuning), tuning[:2000]
    else:
        assert f"browser: skipped ({why})" in done.stdout


def test_reproduce_refuses_a_browser_it_cannot_run_before_running_anything(tmp_path, capsys):
    code = main(["reproduce", "--profile", "quick", "--out", str(tmp_path), "--browser", "yes",
                 "--chromium", str(tmp_path / "no-chromium")])
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("fluidbench: --browser yes: no Chromium at") and "\n" not in err
    assert not (tmp_path / "data").exists()


def test_csvs_concatenate_across_versions_and_reject_others(synthetic, tmp_path, ctx):
    path = harness.run(synthetic, "quick", tmp_path, device="new").path
    old = tmp_path / "old.csv"
    pd.read_csv(path)[list(results.REQUIRED)].assign(device="old").to_csv(old, index=False)
    merged = results.read([path, old])
    assert tuple(merged.columns[:len(results.COLUMNS)]) == results.COLUMNS
    assert (merged["device"] == "old").sum() == (merged["device"] == "new").sum() == 36
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n1,2\n")
    with pytest.raises(InputError, match="missing columns"):
        results.read([bad])


def test_faster_against_a_baseline_that_does_not_take_the_swept_parameter(synthetic):
    # the full field has no eps: its median over its points is the baseline at every eps
    reuse = rows_for(synthetic, {16: 2.0, 32: 3.0, 64: 20.0}, "fake")
    full = rows_for(synthetic, {16: 10.0, 32: 10.0, 64: 10.0}, "other").assign(N=np.nan)
    both = pd.concat([reuse, full])
    spec = {"variant": "fake", "than": "other", "x": "N", "y": "sort"}
    check = verdicts.faster(synthetic, both, both, spec)
    assert check.status == verdicts.PARTLY, check.detail  # faster at 2 of 3 eps
    assert "N=64" in check.detail


# --------------------------------------------------------------------------- performance targets


def _timed_rows(experiment_name, stage, samples):
    """Result rows: {(variant, N, S): [ms, ...]} on one device."""
    rows = []
    for (variant, n, s), values in samples.items():
        for repeat, ms in enumerate(values):
            rows.append({**{c: None for c in results.COLUMNS}, "experiment": experiment_name,
                         "variant": variant, "device": "dev", "renderer": "r", "N": n, "S": s,
                         "stage": stage, "repeat": repeat, "ms": ms,
                         "point": f"variant={variant} N={n} S={s}"})
    return pd.DataFrame(rows)


@pytest.mark.parametrize("counting_ms, status", [(10.0, "met"), (30.0, "**not met**")])
def test_targets_judge_both_sides_of_one_run(counting_ms, status):
    from fluidbench.bench import targets

    rows = _timed_rows("sorting", "sort", {("bitonic", 262144, None): [100.0, 110.0, 90.0],
                                           ("counting", 262144, None): [counting_ms] * 3,
                                           ("counting", 1024, None): [0.001] * 3})
    (outcome,) = targets.counting(rows)
    assert outcome.status == status and "x" in outcome.measured
    mesh = _timed_rows("peers_mesh", "mesh", {("vtk-flyingedges", None, 256): [30.0],
                                              ("fluidbench-compact", None, 256): [61.0]})
    (outcome,) = targets.compact_against_flying_edges(mesh)
    assert outcome.status == "**not met**"  # 2.03x: beyond 2x
    assert targets.counting(rows.iloc[0:0]) == [] and targets.gpu_million(rows) == []


@pytest.mark.parametrize("largest, at_target", [(65536, False), (250000, True)])
def test_incremental_target_is_judged_at_the_largest_coherent_dam_break(largest, at_target):
    """The scaled dam-break holds 250000 particles for the 256K asked: that counts as the
    target's N; a run whose largest N is 64K says the target's N was not measured."""
    from fluidbench.bench import targets

    rows = _timed_rows("incremental_sort", "sort", {
        ("bitonic", largest, None): [600.0] * 3, ("incremental", largest, None): [30.0] * 3,
        ("bitonic", 4096, None): [1.0] * 3, ("incremental", 4096, None): [10.0] * 3})
    rows["scene"] = "dam-break"
    rows["point"] += " dt_scale=1.0 "
    (outcome,) = targets.incremental(rows)
    assert f"N = {largest}" in outcome.measured and "x20" in outcome.measured
    assert (outcome.status == "met") == at_target
    assert ("full profile only" in outcome.measured) != at_target


def test_best_is_judged_stage_by_stage_against_the_report():
    """The worst stage of best, over every frame point both variants measured, decides."""
    from fluidbench.bench import targets

    def frame(sort_best, field_best):
        parts = [_timed_rows("frame", stage, {("report", 16000, 64): [report] * 3,
                                              ("best", 16000, 64): [best] * 3,
                                              ("report", 65536, 64): [4 * report] * 3,
                                              ("best", 65536, 64): [4 * best] * 3})
                 for stage, report, best in (("sort", 20.0, sort_best),
                                             ("field", 50.0, field_best))]
        return pd.concat(parts, ignore_index=True)

    (outcome,) = targets.best_every_stage(frame(2.0, 30.0))
    assert outcome.status == "met" and "x0.6 of its time (field at N = 16000" in outcome.measured
    (outcome,) = targets.best_every_stage(frame(2.0, 60.0))
    assert outcome.status == "**not met**" and "x1.2" in outcome.measured
    assert targets.best_every_stage(frame(2.0, 30.0).iloc[0:0]) == []
    # slower only where best's repetitions are, beyond both runs' spread
    noisy = _timed_rows("frame", "field", {("report", 16000, 64): [45.0, 50.0, 55.0],
                                           ("best", 16000, 64): [48.0, 52.0, 58.0]})
    (outcome,) = targets.best_every_stage(noisy)
    assert outcome.status == "met" and "x1.04 of its time" in outcome.measured
    assert "within both runs' spread" in outcome.measured
    apart = _timed_rows("frame", "field", {("report", 16000, 64): [45.0, 50.0, 55.0],
                                           ("best", 16000, 64): [58.0, 60.0, 62.0]})
    (outcome,) = targets.best_every_stage(apart)
    assert outcome.status == "**not met**" and "beyond both runs' spread" in outcome.measured
