"""fluidbench tune: every pipeline with the same results timed on this device, the fastest
whole frame kept as ``best`` for this renderer and version (and ignored elsewhere)."""

import math

import pytest

from fluidbench import __version__, gl, tune
from fluidbench.bench import catalog, experiment
from fluidbench.cli import main
from fluidbench.scene import Scene

SMALL = {"backend": ("vertex", "compute"), "grid.sort": ("bitonic", "counting"),
         "surface.method": ("classic",)}


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    return tmp_path / "cache" / "fluidbench" / "tuned.toml"


def small_drop():
    return Scene.load("drop").scaled(800).with_values({"surface.samples": 12})


def test_the_choice_is_the_fastest_combination_then_each_layout_beside_it(ctx):
    tuning = tune.tune(small_drop(), steps=2, warmup=1, knobs=SMALL)
    combos = tune.combinations(SMALL)
    layout = {"grid.keys": "linear", "surface.bounds": "domain"}  # the scene's own
    assert [t.config for t in tuning.trials[:len(combos)]] == [{**c, **layout} for c in combos]
    # then each layout's other value on the fastest so far, beside it timed again
    again, morton, again2, fluid = [t.config for t in tuning.trials[len(combos):]]
    fastest = min(tuning.trials[:len(combos)], key=lambda t: t.frame)
    assert again == fastest.config and morton == {**again, "grid.keys": "morton"}
    assert again2["surface.bounds"] == "domain" and fluid == {**again2,
                                                              "surface.bounds": "fluid"}
    assert all(not t.error and set(t.stages) == set(tune.STAGES) for t in tuning.trials)
    assert tuning.choice in (again2, fluid) and set(tuning.choice) == set(SMALL) | set(layout)
    assert tuning.renderer == gl.renderer() and tuning.n == small_drop().n
    per_stage = tuning.fastest_per_stage()
    assert set(per_stage) == set(tune.STAGES)
    for stage, (config, ms) in per_stage.items():
        assert ms == min(t.stages[stage] for t in tuning.trials)
        assert config in {tune.describe(t.config) for t in tuning.trials}


def test_a_combination_that_cannot_run_is_a_trial_with_its_reason(ctx, monkeypatch):
    def refuse(scene, config, steps, warmup):
        if config["backend"] == "compute":
            return tune.Trial(dict(config), {}, "no compute shaders on this device")
        return tune.Trial(dict(config), {"sort": 2.0 if config["grid.sort"] == "bitonic"
                                         else 1.0})

    monkeypatch.setattr(tune, "time_frames", refuse)
    tuning = tune.tune(small_drop(), knobs=SMALL)
    assert tuning.choice == {"backend": "vertex", "grid.sort": "counting",
                             "surface.method": "classic", "grid.keys": "linear",
                             "surface.bounds": "domain"}  # no layout was faster
    assert math.isinf(tuning.trials[len(tune.combinations(SMALL)) - 1].frame)
    assert "no compute shaders" in tune.to_toml(tuning)


def test_the_file_is_read_for_this_device_only(ctx, cache, recwarn):
    assert tune.best() == (tune.DEFAULT, "default")
    tuning = tune.Tuning(gl.renderer(), __version__, "drop", 800, 12,
                         {"backend": "vertex", "grid.sort": "counting",
                          "surface.method": "compact"})
    tune.write(tuning, cache)
    assert tune.best() == (tuning.choice, "tuned")
    other = tune.Tuning("Mali-G710", __version__, "drop", 800, 12, tuning.choice)
    tune.write(other, cache)
    with pytest.warns(UserWarning, match="tuned for 'Mali-G710'.*ignored: run fluidbench tune"):
        assert tune.best() == (tune.DEFAULT, "default")
    text = tune.to_toml(tuning).replace('"compact"', '"marching-squares"')
    cache.write_text(text)
    with pytest.warns(UserWarning, match=r"\[choice\] is not a choice of"):
        assert tune.best() == (tune.DEFAULT, "default")
    # a choice without the sort (a file of layouts alone) is no choice either
    partial = tune.Tuning(gl.renderer(), __version__, "drop", 800, 12, {"grid.keys": "morton"})
    tune.write(partial, cache)
    with pytest.warns(UserWarning, match=r"\[choice\] is not a choice of"):
        assert tune.best() == (tune.DEFAULT, "default")


def test_best_frames_run_the_tuned_choice_and_say_so(ctx, cache):
    choice = {"backend": "vertex", "grid.sort": "counting", "surface.method": "classic"}
    tune.write(tune.Tuning(gl.renderer(), __version__, "drop", 800, 12, choice),
               cache)
    exp = experiment.load("frame")
    point = exp.points("quick", {"N": 800, "S": 12}, ["best"])[0]
    workload = catalog.make("frame", "best", point.values)
    try:
        assert workload.scene.backend == "vertex" and workload.scene.grid.sort == "counting"
        workload.run()
        assert workload.info()["config"] == ("tuned: backend=vertex grid.sort=counting "
                                             "surface.method=classic")
    finally:
        workload.close()


def test_the_command_writes_the_cache_and_the_file_asked_for(ctx, cache, tmp_path, capsys,
                                                           monkeypatch):
    monkeypatch.setattr(tune, "KNOBS", SMALL)
    out = tmp_path / "mine.toml"
    assert main(["tune", "drop", "--particles", "800", "--samples", "12", "--steps", "1",
                 "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "timing 4 pipelines" in text and "fastest: backend=" in text
    assert cache.is_file() and out.read_text() == cache.read_text()
    assert tune.best()[1] == "tuned"
    assert main(["tune", "drop", "--steps", "0"]) == 2
