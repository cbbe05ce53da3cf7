"""Rendering: frames of `drop` show the shaded surface and move with the simulation."""

import numpy as np
import pytest

from fluidbench.pipeline import Simulation
from fluidbench.registry import MESH_METHODS
from fluidbench.scene import Scene
from fluidbench.stages.field import SampleGrid, from_volume
from fluidbench.stages.mesh import draw_surface, upload_field
from fluidbench.stages.render import BACKGROUND, Frame, save_png


def background_share(image):
    bg = np.round(np.asarray(BACKGROUND[:3]) * 255)
    return np.mean(np.all(np.abs(image.astype(int) - bg) <= 1, axis=2))


@pytest.fixture(scope="module")
def falling_drop():
    scene = Scene.load("drop")
    raw = dict(scene.raw)
    # the block falls fast from the start, so a few steps move it by pixels
    raw["fluid"][1]["velocity"] = [0.0, -4.0, 0.0]
    raw["camera"]["size"] = [320, 240]
    raw["surface"]["samples"] = 48
    return Scene.from_dict(raw)


def test_drop_frame_is_not_blank_and_changes(ctx, falling_drop, tmp_path):
    sim = Simulation(falling_drop)
    sim.surface.every = 0
    sim.prepare()
    first = sim.image()
    assert first.shape == (240, 320, 3) and first.dtype == np.uint8
    share = background_share(first)
    assert 0.1 < share < 0.95, f"background covers {share:.0%} of the frame"
    surface = first[~np.all(first == first[0, 0], axis=2)]
    assert surface.std(axis=0).max() > 10, "the surface is not shaded"
    sim.step(10)
    sim.prepare()
    later = sim.image()
    changed = np.mean(np.any(later != first, axis=2))
    assert changed > 0.002, f"only {changed:.2%} of the pixels changed in 10 steps"
    save_png(later, tmp_path / "frame.png")
    from PIL import Image

    np.testing.assert_array_equal(np.asarray(Image.open(tmp_path / "frame.png")), later)
    sim.release()


def test_particles_drawn_as_points(ctx, falling_drop):
    sim = Simulation(falling_drop)
    sim.surface.every = 0
    sim.renderer.particles = True
    sim.prepare()
    image = sim.image().astype(int)
    # the particle colour is red-dominant, the surface blue-dominant
    assert np.mean(image[..., 0] > image[..., 2] + 40) > 0.001
    sim.release()


def test_both_forms_draw_the_same_picture(ctx):
    s = 40
    grid = SampleGrid.from_bounds((0, 0, 0), (1, 1, 1), s)
    x = np.linspace(0, 1, s)
    X, Y, Z = np.meshgrid(x, x, x, indexing="ij")
    field = upload_field(from_volume(0.45 - np.sqrt((X - .5)**2 + (Y - .4)**2 + (Z - .5)**2),
                                     grid.spacing), grid)
    frame = Frame((200, 150))
    images = {}
    for name, choice in MESH_METHODS.items():
        mesher = choice.vertex()
        draw_surface(mesher, field, grid, 0.0, frame)
        images[name] = frame.image()
        mesher.release()
    for image in images.values():
        assert background_share(image) < 0.9
    # the same triangles rasterised: identical up to a few pixels on shared edges
    assert np.mean(np.any(images["classic"] != images["geometry"], axis=2)) < 0.002
    field.release()
    frame.release()


def column_frame(**options):
    from fluidbench.stages.render import Renderer

    scene = Scene.load("column")
    with Simulation(scene, "render") as sim:
        sim.use_renderer(Renderer(scene, (160, 120), particles=True, **options))
        sim.step(2)
        sim.prepare()
        return sim.image().astype(int)


def test_the_tank_is_drawn_and_can_be_left_out(ctx):
    from fluidbench.stages.render import EDGE_COLOUR

    edge = np.round(np.asarray(EDGE_COLOUR) * 255)
    with_tank, without = column_frame(), column_frame(tank=False)
    near_edge = lambda image: np.mean(np.all(np.abs(image - edge) <= 8, axis=2))  # noqa: E731
    assert near_edge(with_tank) > 0.001 and near_edge(without) == 0.0
    assert background_share(with_tank) < background_share(without)


def test_particles_coloured_by_pressure_run_low_to_high_down_the_column(ctx):
    """The column's pressure grows with depth (to about rho0 g H = 3900 Pa): viridis'
    violet at its top, green below."""
    image = column_frame(colour_by="pressure", colour_range=(0.0, 4000.0))
    r, g, b = image[..., 0], image[..., 1], image[..., 2]
    violet = (b > g + 20) & (r > g)
    green = (g > b + 10) & (g > r)
    assert violet.any() and green.any()
    rows = np.arange(image.shape[0])[:, None] * np.ones(image.shape[1])
    assert rows[violet].mean() < rows[green].mean()  # violet above green
    plain = column_frame()
    assert not ((plain[..., 1] > plain[..., 2] + 10) & (plain[..., 1] > plain[..., 0])).any()


def test_annotate_writes_text_and_a_colour_bar_only_where_asked():
    from fluidbench.stages.render import annotate, colour_map

    image = np.full((120, 160, 3), 240, dtype=np.uint8)
    assert annotate(image) is image
    text = annotate(image, "step 10  t = 0.0020 s")
    changed = np.any(text != image, axis=2)
    assert changed[:20, :120].any() and not changed[20:].any()
    bar = annotate(image, None, ("pressure (Pa)", 0.0, 9810.0))
    column = bar[:, -10]
    top, bottom = (colour_map()[[-1, 0]] * 255).round()
    assert np.abs(column[18].astype(int) - top).max() <= 1  # the bar spans rows 18 .. 101
    assert np.abs(column[101].astype(int) - bottom).max() <= 1
