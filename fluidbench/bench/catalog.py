"""Every experiment of the suite, the workload family it measures and the family's variants, in
the report's order: the one list of them.

An experiment is a TOML file in ``experiments/`` (its sweeps, profiles, figure and checks); its
``workload`` names a family below; its ``variants`` are some of the family's.  Each family's
workloads live in their own module (:mod:`~fluidbench.bench.workloads` the report's,
:mod:`~fluidbench.bench.variants` those beyond it, and one module per experiment that brings
its own analysis); none of them knows of this list.  A new implementation of a stage joins by
one line here: a variant name and the factory that makes its workload from a sweep point.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from fluidbench import kernels
from fluidbench.bench import scene_cost, speed_accuracy, validation, variants, workloads
from fluidbench.bench.peers import families as peers
from fluidbench.bench.workloads import Factory, Family, Workload, random_sort, scene_with
from fluidbench.errors import InputError
from fluidbench.pipeline import variant_name

#: The shipped experiments (experiments/NAME.toml) in the report's order, with their family.
EXPERIMENTS: dict[str, str] = {
    "sorting": "sort",                      # 3.1
    "index_search": "index",                # 3.1
    "update_vs_cells": "update",            # 3.2
    "update_vs_particles": "update",        # 3.2
    "scalar_field": "field",                # 3.3
    "marching_cubes": "mesh",               # 3.4
    "frame": "frame",                       # 3: one whole frame, stage by stage
    "speed_accuracy": "accuracy",           # 3: what each speed trade costs in accuracy
    "scene_cost": "scene_cost",             # 3: what building only what a scene needs saves
    "validation": "validation",             # 3: the physics against known answers
    "incremental_sort": "coherent_sort",    # 5: the report's first proposal
    "field_reuse": "field_reuse",           # 5: its second
}


def _with(family: Family, factories: Mapping[str, Factory]) -> Family:
    return dataclasses.replace(family, variants=dict(factories))


_SORTS = [("bitonic", "vertex"), ("bitonic", "compute"), ("counting", "vertex"),
          ("counting", "compute"), ("incremental", "vertex"), ("incremental", "compute")]
_name = variant_name  # bitonic, counting-compute, ...


#: Every workload family by name, with its variants (the CSV's ``variant`` column).
FAMILIES: dict[str, Family] = {f.name: f for f in [
    # the report's figures; its own method first in each
    _with(workloads.SORT, {
        # random keys every repetition leave an incremental sort nothing to reuse: not here
        _name(s, b): random_sort(s, b) for s, b in _SORTS if s != "incremental"}),
    _with(workloads.INDEX, {"binary-search": workloads.binary_search_index()}),
    _with(workloads.UPDATE, {
        "vertex": scene_with("update"),
        **{_name(s, b): scene_with("update", {"grid.sort": s, "backend": b})
           for s, b in _SORTS[1:]}}),
    _with(workloads.FIELD, {
        "full": scene_with("field"),
        "full-compute": scene_with("field", {"backend": "compute"}),
        "reuse": variants.reused_field()}),
    _with(workloads.MESH, {
        "classic": scene_with("mesh", {"surface.method": "classic"}),
        "geometry": scene_with("mesh", {"surface.method": "geometry"}),
        "compact": scene_with("mesh", {"surface.method": "compact"})}),
    _with(workloads.FRAME, {
        "report": scene_with("frame"),
        # the report's pipeline at half precision: the trade a phone's browser measures
        "report-f16": scene_with("frame", {"gpu.storage": "f16"}),
        "report-mediump": scene_with("frame", {"gpu.precision": "mediump"}),
        "best": variants.best_frame(),
        "best-reuse": variants.best_frame(reuse=True)}),
    # the trades and the physics
    _with(speed_accuracy.FAMILY, {
        "report": speed_accuracy.setting(None),
        "geometry": speed_accuracy.setting({"surface.method": "geometry"}),
        # the physics that holds still water still, on the report's pipeline
        "still-water": speed_accuracy.setting(kernels.STILL_WATER),
        # half precision: the phone's own trade (mediump is float32 on desktop drivers)
        "f16": speed_accuracy.setting({"gpu.storage": "f16"}),
        "mediump": speed_accuracy.setting({"gpu.precision": "mediump"})}),
    _with(scene_cost.FAMILY, {name: scene_cost.variant(values)
                              for name, values in scene_cost.VARIANTS.items()}),
    _with(validation.FAMILY, {
        "column": validation.column(),
        "column-cfl": validation.column(cfl_dt=True),
        "pool": validation.column(validation.POOL),
        "column-relaxed": validation.RelaxedColumnWorkload,
        "surge-front": validation.surge_front(),
        "surge-front-small": validation.surge_front(0.5),
        "surge-front-no-slip-viscous": validation.surge_front(1.0, validation.VISCOUS_WALLS),
        "surge-front-small-no-slip-viscous": validation.surge_front(0.5, validation.VISCOUS_WALLS),
        "splishsplash-column": validation.splishsplash("column"),
        "splishsplash-surge-front": validation.splishsplash("front"),
        "splishsplash-surge-front-small": validation.splishsplash("front", 0.5)}),
    # the report's two proposals
    _with(variants.COHERENT_SORT, {_name(s, b): variants.coherent_sort(s, b) for s, b in _SORTS}),
    _with(variants.FIELD_REUSE, {"full": variants.field_reuse(None),
                                 **{v: variants.field_reuse(v) for v in variants.REUSE_FORMS}}),
    # against the tools people know (experiments/peers/peers.toml: one family per work)
    *peers.families(),
]}


def make(family: str, variant: str, params: Mapping[str, Any]) -> Workload:
    """The workload of one sweep point."""
    factories = FAMILIES[family].variants
    if variant not in factories:
        raise InputError(f"variant {variant!r} is not one of {', '.join(factories)} "
                         f"for workload {family}")
    return factories[variant](params)
