"""The simulator's varied look (hdmap.lab.sim.texture): same geometry and labels as the plain
render, more of what real photos have, deterministic, and the plain look unchanged."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from hdmap.cli import app
from hdmap.lab.sim import texture
from hdmap.lab.sim.render import Look, Renderer
from hdmap.lab.sim.session import SimOptions, make_sessions
from hdmap.lab.sim.world import WorldSpec, build_world

WORLD = build_world(WorldSpec(seed=5))


def _frames(style: str, condition: str = "day", k: int = 12, seed: int = 1):
    s = make_sessions(WORLD, SimOptions(sessions=1, seed=5, duration_s=10, fps=2,
                                        style=style))[0]
    cam = s.camera
    r = Renderer(WORLD, cam.K, cam.width, cam.height, Look(condition, "clear", style), seed=seed)
    return r, r.render(cam.enu[k], cam.enu_from_camera[k])


def test_noise_is_smooth_periodic_and_hits_the_lattice() -> None:
    lat = np.random.default_rng(0).random((8, 8))
    i, j = np.meshgrid(np.arange(8.0), np.arange(8.0), indexing="ij")
    np.testing.assert_allclose(texture.noise(lat, i, j), lat)  # at lattice points: the values
    x = np.linspace(-20, 20, 4001)
    y = np.full_like(x, 2.3)
    v = texture.noise(lat, x, y)
    assert v.min() >= 0.0 and v.max() <= 1.0
    assert np.abs(np.diff(v)).max() < 0.05  # continuous
    np.testing.assert_allclose(texture.noise(lat, x + 8.0, y), v, atol=1e-12)  # periodic
    # half-way between two lattice points in x: the mean of the two (smoothstep(0.5) = 0.5)
    np.testing.assert_allclose(texture.noise(lat, np.array([2.5]), np.array([3.0])),
                               [(lat[2, 3] + lat[3, 3]) / 2])


def test_varied_keeps_geometry_and_labels_except_behind_pedestrians() -> None:
    _, plain = _frames("plain")
    _, varied = _frames("varied")
    changed = varied.object_index != plain.object_index
    # a pedestrian only ever comes in front: nearer, and scenery (-1) where it stands
    assert (varied.object_index[changed] == -1).all()
    closer = varied.depth_m < plain.depth_m
    assert changed[~closer].sum() == 0
    same = ~closer
    np.testing.assert_array_equal(varied.depth_m[same], plain.depth_m[same])
    np.testing.assert_array_equal(varied.area_px, plain.area_px)
    assert (varied.object_index >= 0).sum() > 0.9 * (plain.object_index >= 0).sum()


def test_varied_has_texture_where_plain_is_flat() -> None:
    _, plain = _frames("plain")
    _, varied = _frames("varied")
    scenery = (plain.object_index < 0) & np.isfinite(plain.depth_m)

    def detail(bgr: np.ndarray) -> float:
        """Mean absolute horizontal gradient on scenery, above the sensor noise's scale."""
        grey = cv2.GaussianBlur(bgr.astype(np.float64).mean(axis=2), (0, 0), 1.5)
        g = np.abs(np.diff(grey, axis=1))
        return float(g[scenery[:, 1:]].mean())

    assert detail(varied.bgr) > 2.0 * detail(plain.bgr)


def test_dusk_sky_has_clouds_or_gradient_and_night_windows_light_up() -> None:
    r, night = _frames("varied", "night", k=8)
    assert r.variety is not None
    _, night_plain = _frames("plain", "night", k=8)
    scenery = (night.object_index < 0) & np.isfinite(night.depth_m) & (
        night.depth_m > 8)  # away from the headlights
    bright = night.bgr.astype(np.float64).max(axis=2)
    bright_plain = night_plain.bgr.astype(np.float64).max(axis=2)
    assert (bright[scenery] > 150).mean() > 5 * max((bright_plain[scenery] > 150).mean(), 1e-3)


def test_varied_is_deterministic_and_seeded() -> None:
    _, a = _frames("varied", seed=3)
    _, b = _frames("varied", seed=3)
    _, c = _frames("varied", seed=4)
    np.testing.assert_array_equal(a.bgr, b.bgr)
    assert (a.bgr != c.bgr).mean() > 0.1


def test_plain_sessions_are_unchanged_by_the_style_field() -> None:
    a = make_sessions(WORLD, SimOptions(sessions=2, seed=5, duration_s=5, fps=2))
    b = make_sessions(WORLD, SimOptions(sessions=2, seed=5, duration_s=5, fps=2, style="varied"))
    for x, y in zip(a, b, strict=True):
        assert x.look.style == "plain" and y.look.style == "varied"
        assert dataclasses.replace(y.look, style="plain") == x.look
        np.testing.assert_array_equal(x.camera.enu, y.camera.enu)


def test_scenario_look_keeps_the_style() -> None:
    s = make_sessions(WORLD, SimOptions(sessions=1, seed=5, duration_s=5, fps=2,
                                        look=("night", "rain"), style="varied"))[0]
    assert s.look == Look("night", "rain", "varied")


def test_unknown_style_is_refused() -> None:
    with pytest.raises(ValueError, match="style"):
        Renderer(WORLD, np.eye(3), 64, 48, Look("day", "clear", "glossy"))
    res = CliRunner().invoke(app, ["sim", "--out", "/tmp/never-written-style", "--style", "x"])
    assert res.exit_code == 2 and "--style" in res.output


def test_cars_get_paint_glass_and_wheels_and_nothing_else_does() -> None:
    rng = np.random.default_rng(0)
    objects = (("dynamic_obstacle", 0.0, 1.5), ("hydrant", 0.0, 0.8))
    var = texture.draw_variety(rng, "day", 2, np.array([0.0]), np.array([0.0]), objects)
    assert np.isfinite(var.car_paint[0]).all() and not np.isfinite(var.car_paint[1]).any()
    z = np.array([0.1, 0.75, 1.2, 0.1, 0.75, 1.2])  # wheels, body, glass; of each object
    obj = np.array([0, 0, 0, 1, 1, 1], np.int32)
    lit = np.tile([0.6, 0.1, 0.1], (6, 1)) * 0.9  # the simulator's car colour, lit
    before = lit.copy()
    out = texture._cars(var, obj, z, lit, lit.copy(), "day")
    np.testing.assert_array_equal(out[3:], before[3:])  # the hydrant is left alone
    body, wheels, glass = out[1], out[0], out[2]
    # the paint under the same shading: lit at 0.9 of the car colour's mean brightness
    np.testing.assert_allclose(body, var.car_paint[0] * before[1].mean() / 0.267, rtol=1e-6)
    assert wheels.max() < 0.1 and glass.mean() < body.mean() * 0.5 + 0.2
