"""The field, mesh and render commands: outputs, and one line with exit 2 on bad input."""

import numpy as np
import pytest
from conftest import scene_dict, write_toml

from fluidbench.cli import main
from fluidbench.ply import read_ply
from fluidbench.stages.field import SampleGrid, from_volume
from fluidbench.stages.mesh import marching_cubes_reference


@pytest.fixture(scope="module")
def small_scene(tmp_path_factory):
    """A small scene with a [surface] table, as a TOML file."""
    path = tmp_path_factory.mktemp("scene") / "small.toml"
    raw = scene_dict(**{"surface.samples": 24, "surface.iso": 0.5,
                        "surface.method": "geometry", "camera.size": [160, 120]})
    lines = []
    for table in ("domain", "sph", "grid", "surface", "camera"):
        lines.append(f"[{table}]")
        lines += [f"{k} = {v!r}".replace("'", '"') for k, v in raw[table].items()]
    lines += ["[[fluid]]"] + [f"{k} = {v!r}" for k, v in raw["fluid"][0].items()]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_field_then_mesh_from_file_equals_mesh_of_scene(ctx, small_scene, tmp_path, capsys):
    field = tmp_path / "field.npy"
    assert main(["field", str(small_scene), "--steps", "2", "--out", str(field)]) == 0
    values = np.load(field)
    assert values.shape == (24, 24, 24) and values.dtype == np.float32
    assert values.max() > 0.5 > values.min() >= 0.0
    # the fluid box [0.2, 0.6] x [0, 0.4] x [0.2, 0.6]: [i, j, k] = (x, y, z)
    x = np.linspace(0.0, 1.0, 24)
    assert values[np.argmin(abs(x - 0.4)), np.argmin(abs(x - 0.2)), np.argmin(abs(x - 0.4))] > 0.5
    assert values[np.argmin(abs(x - 0.4)), np.argmin(abs(x - 0.8)), np.argmin(abs(x - 0.4))] == 0.0
    meshes = {}
    for method in ("classic", "geometry"):
        out = tmp_path / f"{method}.ply"
        assert main(["mesh", "--field", str(field), "--iso", "0.5", "--method", method,
                     "--out", str(out)]) == 0
        meshes[method] = read_ply(out)
    v, n, f = meshes["classic"]
    assert len(f) > 100 and f.max() < len(v)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)
    assert v.min() >= 0.0 and v.max() <= 1.0
    np.testing.assert_array_equal(meshes["geometry"][2], f)
    # --bounds maps the same mesh affinely
    out = tmp_path / "moved.ply"
    assert main(["mesh", "--field", str(field), "--iso", "0.5", "--bounds", "1", "2", "3",
                 "3", "4", "5", "--method", "classic", "--out", str(out)]) == 0
    np.testing.assert_allclose(read_ply(out)[0], 2.0 * v + [1, 2, 3], atol=1e-5)
    # the scene's own mesh after the same steps: the same field, closed along the walls the
    # fluid rests on
    out = tmp_path / "scene.ply"
    assert main(["mesh", str(small_scene), "--steps", "2", "--out", str(out)]) == 0
    grid = SampleGrid.from_bounds((0, 0, 0), (1, 1, 1), 24)
    closed = marching_cubes_reference(from_volume(values, grid.spacing), grid, 0.5, closed=True)
    v, _, f = read_ply(out)
    assert len(f) == closed.n_triangles and np.all(closed.edge_use() == 2)
    np.testing.assert_allclose(v, closed.vertices, atol=1e-5)
    assert "triangles" in capsys.readouterr().out


def test_render_writes_frames(ctx, small_scene, tmp_path):
    out = tmp_path / "frames"
    assert main(["render", str(small_scene), "--steps", "4", "--every", "2", "--out", str(out),
                 "--size", "64x48", "--points"]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == ["frame_000000.png", "frame_000002.png", "frame_000004.png"]
    from PIL import Image

    assert Image.open(out / names[0]).size == (64, 48)


def exit_code(args):
    """main's return value, or the code of an argparse usage error."""
    try:
        return main(args)
    except SystemExit as exc:
        return exc.code


def bad_field(tmp_path, array, name="bad.npy"):
    path = tmp_path / name
    np.save(path, array)
    return str(path)


@pytest.mark.parametrize("case, message", [
    ("rank", "3-D array"), ("dtype", "dtype"), ("small", "S = 1"), ("cubic", "cubic"),
    ("nan_values", "non-finite"), ("nan_iso", "iso"), ("method", "--method"),
    ("unwritable", "--out"), ("no_input", "exactly one"), ("no_iso", "--iso"),
    ("missing", "cannot read")])
def test_mesh_bad_input_is_one_line_exit_2(ctx, tmp_path, capsys, case, message):
    good = np.zeros((4, 4, 4), dtype=np.float32)
    field = {"rank": np.zeros((4, 4)), "dtype": np.zeros((4, 4, 4), dtype=np.int32),
             "small": np.zeros((1, 1, 1)), "cubic": np.zeros((4, 4, 5)),
             "nan_values": np.full((3, 3, 3), np.nan)}.get(case, good)
    args = ["mesh", "--field", bad_field(tmp_path, field), "--iso", "0.5",
            "--out", str(tmp_path / "m.ply")]
    if case == "nan_iso":
        args[4] = "nan"
    elif case == "method":
        args += ["--method", "marching-squares"]
    elif case == "unwritable":
        (tmp_path / "file").write_text("")
        args[-1] = str(tmp_path / "file" / "m.ply")
    elif case == "no_input":
        args = ["mesh", "--iso", "0.5", "--out", str(tmp_path / "m.ply")]
    elif case == "no_iso":
        del args[3:5]
    elif case == "missing":
        args[2] = str(tmp_path / "nope.npy")
    code = exit_code(args)
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err, err
    assert not (tmp_path / "m.ply").exists()


@pytest.mark.parametrize("args, message", [
    (["field", "column", "--out", "X"], "[surface]"),
    (["field", "drop", "--samples", "1", "--out", "X"], "--samples"),
    (["render", "drop", "--size", "0x10", "--out", "X"], "--size"),
])
def test_field_and_render_bad_input(tmp_path, capsys, args, message):
    args = [str(tmp_path / a) if a == "X" else a for a in args]
    assert exit_code(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err, err


def test_render_video(ctx, small_scene, tmp_path):
    pytest.importorskip("imageio_ffmpeg")
    video = tmp_path / "out.mp4"
    assert main(["render", str(small_scene), "--steps", "2", "--every", "1",
                 "--out", str(tmp_path / "frames"), "--video", str(video)]) == 0
    import imageio.v2 as imageio

    with imageio.get_reader(str(video)) as reader:
        assert sum(1 for _ in reader) == 3


def test_render_video_without_ffmpeg_is_one_line(small_scene, tmp_path, capsys, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # import now raises ImportError
    assert exit_code(["render", str(small_scene), "--out", str(tmp_path / "f"),
                      "--video", str(tmp_path / "v.mp4")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "fluidbench[video]" in err, err
    assert not (tmp_path / "f").exists() or not any((tmp_path / "f").iterdir())


def test_a_render_that_diverges_says_which_frames_it_kept(ctx, tmp_path, capsys):
    """Frames drawn before the bound broke are of checked states and stay; the message names
    them, and nothing after the break is drawn."""
    scene = tmp_path / "heavy.toml"
    write_toml(scene, scene_dict(**{"surface.samples": 16, "camera.size": [32, 24],
                                    "sph.gravity": [0.0, -2e5, 0.0]}))
    out = tmp_path / "frames"
    assert main(["render", str(scene), "--steps", "40", "--every", "20", "--out",
                 str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "diverged at step" in err[0]
    kept = sorted(p.name for p in out.iterdir())
    assert kept and "frame_000000.png" in kept and "frame_000040.png" not in kept
    assert (f"kept the one frame drawn before it (of a state within the bound): "
            f"{out / kept[0]}" if len(kept) == 1 else f"kept the {len(kept)} frames") in err[0]


def test_a_simulate_every_that_diverges_says_which_states_it_kept(ctx, tmp_path, capsys):
    """As render: the states written before the bound broke are of checked states and stay,
    named in the one line; none after the break is written."""
    from fluidbench.saved import load_state

    scene = tmp_path / "heavy.toml"
    write_toml(scene, scene_dict(**{"sph.gravity": [0.0, -2e5, 0.0]}))
    out = tmp_path / "states"
    assert main(["simulate", str(scene), "--steps", "40", "--every", "20", "--out",
                 str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "diverged at step" in err[0], err
    kept = sorted(out.iterdir())
    assert kept and kept[0].name == "state_000000.npz"
    assert "state_000040.npz" not in {p.name for p in kept}
    assert (f"kept the one state written before it (of a state within the bound): "
            f"{kept[0]}" if len(kept) == 1 else f"kept the {len(kept)} states") in err[0]
    _, snapshot = load_state(kept[0])
    assert int(snapshot["step"]) == 0  # the scene's first state, whole


def test_a_render_refused_after_its_folder_was_made_leaves_no_folder(ctx, tmp_path, capsys):
    """A camera found bad once the scene is built: the folder the command made goes again,
    and one that was there stays."""
    scene = tmp_path / "s.toml"
    write_toml(scene, scene_dict(**{"surface.samples": 16, "camera.size": [32, 24]}))
    for out, existed in ((tmp_path / "new" / "frames", False), (tmp_path / "old", True)):
        if existed:
            out.mkdir()
        assert main(["render", str(scene), "--steps", "2", "--out", str(out), "--eye", "0.1",
                     "0.1", "0.1", "--target", "0.1", "0.1", "0.1"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "camera eye and target coincide" in err[0], err
        assert out.exists() == existed
    assert not (tmp_path / "new").exists()  # the parent it made went too


def test_a_field_file_carries_its_bounds_and_iso(ctx, tmp_path, capsys):
    """FIELD.npz holds where its samples lie and its iso, so mesh --field needs neither; its
    mesh is closed at the border as the scene's own is (the pool rests on the floor and the
    walls: plain marching cubes, --open, leaves it open there)."""
    field = tmp_path / "field.npz"
    assert main(["field", "drop", "--samples", "24", "--out", str(field)]) == 0
    data = np.load(field)
    assert data["phi"].shape == (24, 24, 24) and float(data["iso"]) == 0.5
    np.testing.assert_array_equal(data["lo"], [0, 0, 0])
    np.testing.assert_array_equal(data["hi"], [1, 1, 1])
    assert "[surface]" in str(data["scene"]) and int(data["step"]) == 0
    closed, opened, scene = (tmp_path / f"{n}.ply" for n in ("closed", "open", "scene"))
    assert main(["mesh", "--field", str(field), "--out", str(closed)]) == 0
    assert main(["mesh", "--field", str(field), "--open", "--out", str(opened)]) == 0
    assert main(["mesh", "drop", "--samples", "24", "--method", "classic", "--out",
                 str(scene)]) == 0
    from fluidbench.stages.mesh import Mesh

    def edge_use(path):
        v, n, f = read_ply(path)
        return Mesh(v, n, f, np.arange(len(v))).edge_use()

    assert np.all(edge_use(closed) == 2) and np.any(edge_use(opened) == 1)
    np.testing.assert_array_equal(read_ply(closed)[2], read_ply(scene)[2])
    np.testing.assert_allclose(read_ply(closed)[0], read_ply(scene)[0], atol=1e-6)


def test_render_writes_the_mesh_sequence_beside_the_frames(ctx, small_scene, tmp_path,
                                                           capsys):
    out = tmp_path / "frames"
    assert main(["render", str(small_scene), "--steps", "4", "--every", "2", "--mesh-every",
                 "4", "--size", "32x24", "--out", str(out)]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert [n for n in names if n.startswith("mesh_")] == ["mesh_000000.ply", "mesh_000004.ply"]
    assert len(read_ply(out / "mesh_000004.ply")[2]) > 0
    assert main(["render", str(small_scene), "--every", "2", "--mesh-every", "3", "--out",
                 str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--mesh-every 3" in err and "--every 2" in err


def test_render_draws_particles_of_a_scene_without_surface(ctx, tmp_path, capsys):
    out = tmp_path / "frames"
    assert main(["render", "column", "--steps", "2", "--every", "2", "--size", "64x48",
                 "--colour-by", "speed", "--overlay", "--out", str(out)]) == 0
    from PIL import Image

    with Image.open(out / "frame_000002.png") as image:
        pixels = np.asarray(image).astype(int)
    assert pixels.std() > 10  # not a blank frame
    assert main(["render", "column", "--method", "compact", "--out", str(tmp_path / "x")]) == 2
    assert "[surface]" in capsys.readouterr().err


def test_render_video_fps_and_a_failed_video_is_an_error(ctx, small_scene, tmp_path, capsys,
                                                         monkeypatch):
    pytest.importorskip("imageio_ffmpeg")
    import imageio.v2 as imageio

    video = tmp_path / "v.mp4"
    assert main(["render", str(small_scene), "--steps", "2", "--every", "1", "--fps", "5",
                 "--size", "32x24", "--out", str(tmp_path / "f"), "--video", str(video)]) == 0
    with imageio.get_reader(str(video)) as reader:
        assert reader.get_meta_data()["fps"] == 5
    capsys.readouterr()
    monkeypatch.setenv("IMAGEIO_FFMPEG_EXE", "/bin/false")  # an encoder that fails
    failed = tmp_path / "failed.mp4"
    assert main(["render", str(small_scene), "--steps", "2", "--every", "1", "--size", "32x24",
                 "--out", str(tmp_path / "g"), "--video", str(failed)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--video" in err and "ffmpeg" in err, err
    assert not failed.exists() and not list(tmp_path.glob(".failed*"))


def test_an_odd_frame_size_for_a_video_is_refused_before_any_work(small_scene, tmp_path,
                                                                  capsys, monkeypatch):
    from fluidbench import pipeline

    monkeypatch.setattr(pipeline, "Simulation", None)  # building one would fail the test
    assert main(["render", str(small_scene), "--size", "33x24", "--out", str(tmp_path / "f"),
                 "--video", str(tmp_path / "v.mp4")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "33x24" in err and "even" in err
    assert not (tmp_path / "f").exists()
