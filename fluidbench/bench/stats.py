"""The statistics every table, figure and verdict is made of: the median and quartiles of one
sweep point's repetitions (:func:`summarize`), and of every point of a set of rows
(:func:`summary`)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd


@dataclass(frozen=True)
class Stats:
    median: float
    q1: float
    q3: float
    n: int

    @property
    def iqr(self) -> float:
        return self.q3 - self.q1


def summarize(samples: Sequence[float]) -> Stats:
    """Median and quartiles (linear interpolation between order statistics)."""
    values = np.asarray(samples, dtype=np.float64)
    if values.size == 0:
        raise ValueError("no samples to summarize")
    q1, median, q3 = np.percentile(values, [25.0, 50.0, 75.0])
    return Stats(float(median), float(q1), float(q3), int(values.size))


def summary(rows: pd.DataFrame, y: str, by: list[str]) -> pd.DataFrame:
    """Median, quartiles and repetitions of y (a stage, or stages joined by ``+`` summed per
    repetition) for every sweep point, with the ``by`` columns kept."""
    parts = y.split("+")
    rows = rows[rows["stage"].isin(parts) & rows["ms"].notna()]
    keys = ["device", "variant", "point"]
    if rows.empty:
        return pd.DataFrame(columns=list(dict.fromkeys([*keys, *by, "median", "q1", "q3", "n"])))
    # a sample is one repetition of one run: runs pooled by the reader stay apart here, so
    # two runs' repetition 0 are two samples, never one summed time
    run = rows["run"].fillna("").astype(str) if "run" in rows else ""
    rows = rows.assign(run_=run)
    per_repeat = rows.groupby([*keys, "run_", "repeat"], dropna=False).agg(
        ms=("ms", "sum"), stages=("stage", "nunique")).reset_index()
    per_repeat = per_repeat[per_repeat["stages"] == len(parts)]
    stats = per_repeat.groupby(keys, dropna=False)["ms"].agg(list).reset_index()
    described = [summarize(samples) for samples in stats["ms"]]
    stats = stats.drop(columns="ms").assign(
        median=[d.median for d in described], q1=[d.q1 for d in described],
        q3=[d.q3 for d in described], n=[d.n for d in described])
    extra = [c for c in by if c not in keys]
    first = rows.groupby(keys, dropna=False)[extra].first().reset_index() if extra else None
    out = stats if first is None else stats.merge(first, on=keys, how="left")
    return out
