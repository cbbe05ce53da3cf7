"""The explicit rules that decide, from the measured rows alone, whether a claim of the report
holds on a device.

An experiment lists its checks (``[[checks]]`` with a ``rule`` and its arguments); each rule
returns a :class:`Check`: ``holds``, ``partly``, ``fails`` or ``unmeasured``, with the numbers
that decided it.  The verdict combines them: every measured check holds -> reproduced; none
holds or partly holds -> not reproduced; otherwise partly.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from fluidbench.bench.experiment import CHECK_ARGUMENTS, Experiment
from fluidbench.bench.results import STAGES
from fluidbench.bench.stats import summary

HOLDS, PARTLY, FAILS, UNMEASURED = "holds", "partly", "fails", "unmeasured"

#: Thresholds of the trend rules.  A trend holds when the rank correlation of time with the
#: swept size is at least TREND_RHO and the time changes by at least TREND_RATIO end to end;
#: it partly holds when the correlation has the right sign and the ends differ the right way.
TREND_RHO = 0.9
TREND_RATIO = 1.5


@dataclass(frozen=True)
class Check:
    what: str
    status: str
    detail: str


@dataclass(frozen=True)
class Verdict:
    device: str
    verdict: str  # reproduced | not reproduced | partly | not measured
    checks: tuple[Check, ...]


def _spearman(x: np.ndarray, y: np.ndarray) -> float:
    if len(x) < 2 or np.all(x == x[0]) or np.all(y == y[0]):
        return 0.0
    rx, ry = pd.Series(x).rank().to_numpy(), pd.Series(y).rank().to_numpy()
    return float(np.corrcoef(rx, ry)[0, 1])


def _fmt(ms: float) -> str:
    return f"{ms:.3g} ms"


def _lines(table: pd.DataFrame, series: list[str]) -> list[tuple[str, pd.DataFrame]]:
    if not series:
        return [("", table)]
    out = []
    for key, part in table.groupby(series, dropna=False):
        key = key if isinstance(key, tuple) else (key,)
        out.append((", ".join(f"{s}={_num(v)}" for s, v in zip(series, key, strict=True)), part))
    return out


def _num(value: Any) -> str:
    if isinstance(value, float) and value.is_integer():
        return str(int(value))
    if isinstance(value, float):
        return f"{value:.3g}"
    return str(value)


def _combine(statuses: list[str]) -> str:
    if not statuses:
        return UNMEASURED
    if all(s == HOLDS for s in statuses):
        return HOLDS
    if all(s == FAILS for s in statuses):
        return FAILS
    return PARTLY


def _trend(exp: Experiment, rows: pd.DataFrame, spec: Mapping[str, Any], sign: int) -> Check:
    x, y = spec.get("x", exp.figure.x), spec.get("y", exp.figure.y)
    what = spec.get("what", f"{y} {'grows' if sign > 0 else 'falls'} with {x}")
    variant = spec.get("variant", exp.variants[0])
    series = [s for s in exp.figure.series if s != x]
    table = summary(rows[rows["variant"] == variant], y, [x, *series])
    statuses, details = [], []
    for label, line in _lines(table, series):
        line = line.dropna(subset=[x]).sort_values(x)
        if len(line) < 2:
            continue
        xs, ms = line[x].to_numpy(float), line["median"].to_numpy(float)
        rho = _spearman(xs, ms)
        ratio = ms[-1] / ms[0] if sign > 0 else ms[0] / ms[-1]
        if sign * rho >= TREND_RHO and ratio >= TREND_RATIO:
            statuses.append(HOLDS)
        elif sign * rho > 0 and ratio > 1.0:
            statuses.append(PARTLY)
        else:
            statuses.append(FAILS)
        details.append(f"{label + ': ' if label else ''}{_fmt(ms[0])} at {x}={_num(xs[0])} -> "
                       f"{_fmt(ms[-1])} at {x}={_num(xs[-1])} (x{ms[-1] / ms[0]:.3g}, "
                       f"rank correlation {rho:+.2f})")
    if not statuses:
        return Check(what, UNMEASURED, f"fewer than two {x} values measured")
    return Check(what, _combine(statuses), "; ".join(details))


def grows(exp: Experiment, rows: pd.DataFrame, everything: pd.DataFrame,
          spec: Mapping[str, Any]) -> Check:
    return _trend(exp, rows, spec, +1)


def falls(exp: Experiment, rows: pd.DataFrame, everything: pd.DataFrame,
          spec: Mapping[str, Any]) -> Check:
    return _trend(exp, rows, spec, -1)


def coverage_falls(exp: Experiment, rows: pd.DataFrame, everything: pd.DataFrame,
                   spec: Mapping[str, Any]) -> Check:
    """The accuracy cost: the share of true neighbours the query visits drops as x grows and
    falls below ``below`` (default 0.95) somewhere in the sweep."""
    x = spec.get("x", exp.figure.x)
    what = spec.get("what", f"query coverage falls as {x} grows")
    below = float(spec.get("below", 0.95))
    cov = rows.dropna(subset=["coverage", x]).groupby(x)["coverage"].min().sort_index()
    if len(cov) < 2:
        return Check(what, UNMEASURED, "coverage not measured at two values of " + x)
    first, last = float(cov.iloc[0]), float(cov.iloc[-1])
    detail = (f"the query sees {100 * first:.1f} % of the true neighbours at {x}="
              f"{_num(cov.index[0])} and {100 * last:.1f} % at {x}={_num(cov.index[-1])}")
    if last < first and cov.min() < below:
        return Check(what, HOLDS, detail)
    if last < first:
        return Check(what, PARTLY, detail + f" (never below {100 * below:.0f} %)")
    return Check(what, FAILS, detail)


def cheap(exp: Experiment, rows: pd.DataFrame, everything: pd.DataFrame,
          spec: Mapping[str, Any]) -> Check:
    """``stage`` costs at most ``ratio`` times ``than`` at every point (partly: at half)."""
    stage, than, ratio = spec["stage"], spec["than"], float(spec.get("ratio", 0.25))
    what = spec.get("what", f"{stage} costs at most {ratio:g} x {than}")
    variant = spec.get("variant", exp.variants[0])
    mine = rows[rows["variant"] == variant]
    a = summary(mine, stage, ["N", "C"]).set_index("point")
    b = summary(mine, than, []).set_index("point")
    common = a.index.intersection(b.index)
    if common.empty:
        return Check(what, UNMEASURED, f"{stage} and {than} not measured at the same points")
    share = a.loc[common, "median"] / b.loc[common, "median"]
    ok = float((share <= ratio).mean())
    worst = share.idxmax()
    detail = (f"{stage}/{than} = {share.min():.3g} ... {share.max():.3g} over {len(common)} "
              f"points (worst at N={_num(a.loc[worst, 'N'])}, C={_num(a.loc[worst, 'C'])}: "
              f"{_fmt(a.loc[worst, 'median'])} against {_fmt(b.loc[worst, 'median'])})")
    status = HOLDS if ok == 1.0 else PARTLY if ok >= 0.5 else FAILS
    return Check(what, status, detail)


def devices_similar(exp: Experiment, rows: pd.DataFrame, everything: pd.DataFrame,
                    spec: Mapping[str, Any]) -> Check:
    """Across every device measured: the slowest over the fastest, per point, stays within
    ``max_ratio`` (its median over the points decides)."""
    stage, limit = spec["stage"], float(spec.get("max_ratio", 3.0))
    what = spec.get("what", f"{stage} differs little between devices")
    table = summary(everything[everything["variant"] == spec.get("variant", exp.variants[0])],
                    stage, [])
    devices = sorted(table["device"].astype(str).unique())
    if len(devices) < 2:
        return Check(what, UNMEASURED, f"only one device measured ({', '.join(devices)})")
    wide = table.pivot_table(index="point", columns="device", values="median").dropna()
    if wide.empty:
        return Check(what, UNMEASURED, "no sweep point measured on two devices")
    spread = wide.max(axis=1) / wide.min(axis=1)
    typical = float(spread.median())
    detail = (f"slowest/fastest device ({', '.join(devices)}): median x{typical:.3g} over "
              f"{len(spread)} points, x{spread.min():.3g} ... x{spread.max():.3g}")
    status = HOLDS if typical <= limit else PARTLY if spread.min() <= limit else FAILS
    return Check(what, status, detail)


def _frame_stages(everything: pd.DataFrame, device: str) -> pd.Series | None:
    """Median ms per pipeline stage of the ``frame`` experiment's report variant on a device
    (its largest point, the most demanding frame measured)."""
    rows = everything[(everything["experiment"] == "frame")
                      & (everything["device"].astype(str) == device)]
    if rows.empty:
        return None
    rows = rows[rows["variant"] == rows["variant"].iloc[0]]
    biggest = rows.sort_values(["N", "S"]).iloc[-1]["point"]
    rows = rows[(rows["point"] == biggest) & (rows["stage"] != "frame")]
    medians = rows.groupby("stage")["ms"].median()
    return medians.reindex([s for s in STAGES if s in medians.index])


def share_of_frame(exp: Experiment, rows: pd.DataFrame, everything: pd.DataFrame,
                   spec: Mapping[str, Any]) -> Check:
    """From the ``frame`` experiment on the same device: ``stage``'s share of the whole frame
    is at least ``min_share``; with ``largest = true`` it must be the largest stage (partly:
    the second largest)."""
    stage = spec["stage"]
    largest = bool(spec.get("largest", False))
    min_share = float(spec.get("min_share", 0.0))
    what = spec.get("what", f"{stage} is a major share of a frame")
    device = str(rows["device"].iloc[0]) if not rows.empty else ""
    medians = _frame_stages(everything, device)
    if medians is None or stage not in medians.index:
        return Check(what, UNMEASURED, f"no whole-frame measurement on {device or 'this device'} "
                     "(run the frame experiment)")
    share = float(medians[stage] / medians.sum())
    ranked = medians.sort_values(ascending=False)
    rank = list(ranked.index).index(stage) + 1
    detail = (f"{stage} is {100 * share:.1f} % of the frame ({_fmt(medians[stage])} of "
              f"{_fmt(medians.sum())}), rank {rank} of {len(ranked)} stages; largest: "
              f"{ranked.index[0]} {_fmt(ranked.iloc[0])}")
    if largest:
        status = HOLDS if rank == 1 else PARTLY if rank == 2 else FAILS
    else:
        status = HOLDS if share >= min_share else PARTLY if share >= min_share / 2 else FAILS
    return Check(what, status, detail)


def _pair(exp: Experiment, rows: pd.DataFrame, spec: Mapping[str, Any]) -> tuple[
        str, str, str, str, pd.DataFrame]:
    a, b = spec["variant"], spec["than"]
    x, y = spec.get("x", exp.figure.x), spec.get("y", exp.figure.y)
    table = summary(rows[rows["variant"].isin([a, b])], y, [x])
    baseline = table[table["variant"] == b]
    if len(baseline) and baseline[x].isna().all():
        # the baseline does not take the swept parameter (the full field has no eps): its
        # median over all its points stands against the variant at every x
        table = table[table["variant"] == a]
        wide = table.pivot_table(index=x, columns="variant", values="median")
        wide[b] = float(np.median(baseline["median"].to_numpy(float)))
        return a, b, x, y, wide.dropna()
    wide = table.pivot_table(index=x, columns="variant", values="median")
    return a, b, x, y, wide.dropna()


def faster(exp: Experiment, rows: pd.DataFrame, everything: pd.DataFrame,
           spec: Mapping[str, Any]) -> Check:
    """Variant ``variant`` is faster than ``than`` at every x (partly: at half of them)."""
    a, b, x, _, wide = _pair(exp, rows, spec)
    what = spec.get("what", f"{a} is faster than {b}")
    if wide.empty or a not in wide or b not in wide:
        return Check(what, UNMEASURED, f"{a} and {b} not both measured")
    speedup = wide[b] / wide[a]
    ok = float((speedup > 1.0).mean())
    detail = ", ".join(f"{x}={_num(v)}: {_fmt(wide.loc[v, a])} vs {_fmt(wide.loc[v, b])} "
                       f"(x{speedup[v]:.2f})" for v in wide.index)
    status = HOLDS if ok == 1.0 else PARTLY if ok >= 0.5 else FAILS
    return Check(what, status, detail)


def scales_better(exp: Experiment, rows: pd.DataFrame, everything: pd.DataFrame,
                  spec: Mapping[str, Any]) -> Check:
    """Variant ``variant`` has the smaller log-log slope of time against x than ``than``
    (partly: larger, but within 10 %)."""
    a, b, x, _, wide = _pair(exp, rows, spec)
    what = spec.get("what", f"{a} scales better with {x} than {b}")
    if len(wide) < 2 or a not in wide or b not in wide:
        return Check(what, UNMEASURED, f"{a} and {b} not both measured at two values of {x}")
    logx = np.log(wide.index.to_numpy(float))
    slope = {v: float(np.polyfit(logx, np.log(wide[v].to_numpy(float)), 1)[0]) for v in (a, b)}
    detail = (f"time ~ {x}^{slope[a]:.2f} for {a}, {x}^{slope[b]:.2f} for {b}; speed-up "
              f"x{wide[b].iloc[0] / wide[a].iloc[0]:.2f} at {x}={_num(wide.index[0])}, "
              f"x{wide[b].iloc[-1] / wide[a].iloc[-1]:.2f} at {x}={_num(wide.index[-1])}")
    if slope[a] <= slope[b]:
        return Check(what, HOLDS, detail)
    return Check(what, PARTLY if slope[a] <= 1.1 * slope[b] else FAILS, detail)


Rule = Callable[[Experiment, pd.DataFrame, pd.DataFrame, Mapping[str, Any]], Check]
RULES: dict[str, Rule] = {
    "grows": grows, "falls": falls, "coverage_falls": coverage_falls, "cheap": cheap,
    "devices_similar": devices_similar, "share_of_frame": share_of_frame, "faster": faster,
    "scales_better": scales_better,
}

# every rule an experiment file may name is implemented here, and no other
assert set(RULES) == set(CHECK_ARGUMENTS), sorted(set(RULES) ^ set(CHECK_ARGUMENTS))

VERDICTS = {HOLDS: "reproduced", FAILS: "not reproduced", PARTLY: "partly",
            UNMEASURED: "not measured"}


def judge(exp: Experiment, everything: pd.DataFrame) -> list[Verdict]:
    """One verdict per device that ran the experiment."""
    mine = everything[everything["experiment"] == exp.name]
    verdicts = []
    for device in sorted(mine["device"].astype(str).unique()):
        rows = mine[mine["device"].astype(str) == device]
        checks = tuple(RULES[spec["rule"]](exp, rows, everything, spec) for spec in exp.checks)
        measured = [c.status for c in checks if c.status != UNMEASURED]
        verdicts.append(Verdict(device, VERDICTS[_combine(measured)], checks))
    return verdicts
