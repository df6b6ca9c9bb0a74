"""The simulator's ``varied`` look (issue 19): what a real street has and the flat-shaded
render lacks, painted over it so that a detector trained on these frames cannot tell "one of
our objects" from "anything else" by flatness or by a clean sky alone.

- sky: a colour per session drawn around the light's own (day blue or overcast grey, dusk from
  dark blue to orange, night black-blue with a city glow), and clouds (fractal noise over the
  ray's direction, so they stay put while the camera moves);
- facades: tone drift, windows on every floor (sky-coloured glass by day, some lit at night),
  shop fronts on the ground floor, and vegetation in front of some of them;
- ground: grainy, patched asphalt with dashed lane lines (not a class of ours: the solid
  white marking is), paved sidewalks, grass and gravel beyond;
- pedestrians on the sidewalks (not a class of ours), hiding what is behind them;
- objects of ours keep their colour, give or take a tone per object and a little grain;
- per frame: exposure, gamma, white balance and vignetting.

Pure functions of the frame, the camera and seeded generators. Depth and the per-pixel object
ids change only where a pedestrian stands in front, so labels stay exact.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import NDArray

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]
LATTICE = 64
ROAD_HALF_M, WALK_OUTER_M = 7.0, 11.0  # hdmap.lab.sim.world: road half-width, road + sidewalk


def noise(lattice: F64, x: F64 | NDArray[np.floating] | float,
          y: F64 | NDArray[np.floating] | float) -> F64:
    """Smooth value noise in [0, 1]: ``lattice`` (n, n) random, bilinear with smoothstep,
    periodic in n."""
    xf, yf = np.asarray(x, np.float64), np.asarray(y, np.float64)
    out = _noise(lattice, xf.ravel(), np.broadcast_to(yf, xf.shape).ravel())
    return out.reshape(xf.shape)


@njit(cache=True, nogil=True)
def _noise(lattice: F64, x: F64, y: F64) -> F64:  # pragma: no cover
    n = lattice.shape[0]
    out = np.empty(x.shape[0])
    for k in range(x.shape[0]):
        xi, yi = np.floor(x[k]), np.floor(y[k])
        fx, fy = x[k] - xi, y[k] - yi
        fx, fy = fx * fx * (3 - 2 * fx), fy * fy * (3 - 2 * fy)
        i0, j0 = int(xi) % n, int(yi) % n
        i1, j1 = (i0 + 1) % n, (j0 + 1) % n
        top = lattice[i0, j0] * (1 - fx) + lattice[i1, j0] * fx
        bottom = lattice[i0, j1] * (1 - fx) + lattice[i1, j1] * fx
        out[k] = top * (1 - fy) + bottom * fy
    return out


def fbm(lattice: F64, x: F64, y: F64, octaves: int = 4) -> F64:
    """Fractal sum of ``noise`` octaves, normalised to [0, 1]."""
    total, amp, norm = np.zeros_like(x), 1.0, 0.0
    for k in range(octaves):
        f = 2.0 ** k
        total += amp * noise(lattice, x * f + 17.0 * k, y * f + 31.0 * k)
        norm += amp
        amp *= 0.5
    return total / norm


def cell(lattice: F64, i: F64 | float, j: F64 | float) -> F64:
    """A random value per integer cell (i, j)."""
    n = lattice.shape[0]
    return lattice[np.floor(i).astype(np.int64) % n, np.floor(j).astype(np.int64) % n]


@dataclass(frozen=True, slots=True)
class Sky:
    top: F64
    horizon: F64
    cloud: F64
    cover: float  # 0 clear .. 1 overcast


@dataclass(frozen=True, slots=True)
class Variety:
    """One session's draw of the varied look."""

    lattices: F64  # (6, n, n)
    sky: Sky
    white_balance: F64
    object_tone: F64  # per object index
    car_paint: F64  # (objects, 3) body colour where the object is a car, else nan
    car_z: F64  # (objects, 2) bottom and height of each object's box (m)
    pedestrians: F64  # (P, 6): e, n, height m, shirt r g b
    trousers: F64  # (P, 3)
    lit_share: float


def _jitter(rng: np.random.Generator, rgb: tuple[float, float, float], s: float) -> F64:
    return np.clip(np.array(rgb) * rng.uniform(1 - s, 1 + s, 3), 0.0, 1.0)


def draw_sky(rng: np.random.Generator, condition: str) -> Sky:
    if condition == "day":
        if rng.random() < 0.3:  # overcast
            g = rng.uniform(0.6, 0.85)
            return Sky(_jitter(rng, (g, g, g * 1.03), 0.04), _jitter(rng, (g, g, g), 0.04),
                       _jitter(rng, (g * 0.8, g * 0.8, g * 0.82), 0.05), rng.uniform(0.6, 1.0))
        return Sky(_jitter(rng, (0.35, 0.55, 0.92), 0.2), _jitter(rng, (0.78, 0.86, 0.96), 0.08),
                   _jitter(rng, (0.95, 0.95, 0.95), 0.05), rng.uniform(0.0, 0.7))
    if condition == "dusk":
        top = rng.choice([0, 1, 2])
        tops = ((0.08, 0.13, 0.38), (0.2, 0.2, 0.45), (0.35, 0.3, 0.5))
        hors = ((0.95, 0.55, 0.3), (0.9, 0.45, 0.45), (0.6, 0.55, 0.65))
        return Sky(_jitter(rng, tops[top], 0.25), _jitter(rng, hors[int(rng.integers(3))], 0.15),
                   _jitter(rng, (0.6, 0.4, 0.45), 0.3), rng.uniform(0.0, 0.8))
    return Sky(_jitter(rng, (0.02, 0.03, 0.08), 0.4), _jitter(rng, (0.14, 0.1, 0.08), 0.4),
               _jitter(rng, (0.1, 0.08, 0.08), 0.4), rng.uniform(0.0, 0.8))


CAR_COLOURS = ((0.85, 0.85, 0.85), (0.62, 0.63, 0.65), (0.35, 0.35, 0.37), (0.06, 0.06, 0.07),
               (0.1, 0.15, 0.35), (0.55, 0.08, 0.08), (0.7, 0.65, 0.55), (0.2, 0.3, 0.25))


def draw_variety(rng: np.random.Generator, condition: str, n_objects: int,
                 street_x: F64, avenue_y: F64,
                 objects: tuple[tuple[str, float, float], ...] = ()) -> Variety:
    """``objects``: per object index its class, box bottom and height (m); cars among them
    get a body colour, glass and wheels."""
    lat = rng.random((6, LATTICE, LATTICE))
    n_ped = 400
    along_e = rng.random(n_ped) < 0.5
    side = rng.choice([-1.0, 1.0], n_ped) * rng.uniform(ROAD_HALF_M + 0.6, WALK_OUTER_M - 0.4,
                                                         n_ped)
    e_span = (street_x[0] - 60.0, street_x[-1] + 60.0)
    n_span = (avenue_y[0] - 50.0, avenue_y[-1] + 50.0)
    e = np.where(along_e, rng.uniform(*e_span, n_ped), rng.choice(street_x, n_ped) + side)
    n = np.where(along_e, rng.choice(avenue_y, n_ped) + side, rng.uniform(*n_span, n_ped))
    peds = np.column_stack([e, n, rng.uniform(1.5, 1.9, n_ped), rng.random((n_ped, 3))])
    trousers = rng.uniform(0.05, 0.45, (n_ped, 1)) * rng.uniform(0.8, 1.2, (n_ped, 3))
    n_obj = max(n_objects, 1)
    paint = np.full((n_obj, 3), np.nan)
    car_z = np.zeros((n_obj, 2))
    for i, (cls, bottom, height) in enumerate(objects):
        car_z[i] = bottom, height
        if cls == "dynamic_obstacle":
            paint[i] = np.array(CAR_COLOURS[int(rng.integers(len(CAR_COLOURS)))]) * rng.uniform(
                0.9, 1.1)
    return Variety(lat, draw_sky(rng, condition), rng.uniform(0.92, 1.08, 3),
                   rng.uniform(0.8, 1.15, n_obj), paint, car_z, peds, trousers,
                   float(rng.uniform(0.15, 0.45)))


def sky_rgb(var: Variety, dirs_enu: F64) -> F64:
    """Sky colour per ray (h, w, 3) from the rays' ENU directions."""
    d = dirs_enu / np.linalg.norm(dirs_enu, axis=-1, keepdims=True)
    elev = np.arcsin(np.clip(d[..., 2], -1, 1))
    az = np.arctan2(d[..., 1], d[..., 0])
    a = np.clip(elev * 2.5, 0, 1)[..., None] ** 0.8
    base = (1 - a) * var.sky.horizon + a * var.sky.top
    # clouds: flatter towards the horizon (x stretched by 1/elevation), fixed in the sky
    e = np.maximum(elev, 0.02)
    x, y = az * 4.0, 1.5 / e
    density = fbm(var.lattices[0], x * 2.0, y * 0.7, 5)
    t = (density - 0.5) / 0.12  # about a z-score: fbm gathers round 0.5
    c = np.clip((t - (1.0 - 2.0 * var.sky.cover) * 1.5) * 0.8, 0.0, 1.0)[..., None]
    shade = (0.8 + 0.3 * fbm(var.lattices[1], x * 5.0, y * 2.0, 3))[..., None]
    out: F64 = base * (1 - c) + var.sky.cloud * shade * c
    return out


def _facade(var: Variety, p: F64, rgb: F64, condition: str, sky: F64) -> F64:
    e, n, z = p[:, 0], p[:, 1], p[:, 2]
    s = e + n  # along either kind of facade (boxes are axis-aligned)
    tone = 0.85 + 0.3 * noise(var.lattices[2], s / 37.0, z / 53.0)
    hue = np.stack([1 + 0.12 * (noise(var.lattices[3], s / 29.0, 0.5) - 0.5),
                    np.ones_like(s),
                    1 - 0.12 * (noise(var.lattices[3], s / 29.0, 7.5) - 0.5)], -1)
    grain = 0.93 + 0.14 * noise(var.lattices[4], s * 3.0, z * 3.0)
    out = rgb * (tone * grain)[:, None] * hue
    # upper floors: a window 1.4 x 1.6 m every 2.8 m, on 3.3 m floors from 3.5 m up
    col, floor = s / 2.8, (z - 3.5) / 3.3
    fu, fv = col - np.floor(col), floor - np.floor(floor)
    win = (z > 3.5) & (fu > 0.25) & (fu < 0.75) & (fv > 0.25) & (fv < 0.73)
    frame = (z > 3.5) & (fu > 0.21) & (fu < 0.79) & (fv > 0.2) & (fv < 0.78) & ~win
    # ground floor: shop fronts, 4.5 of every 6 m, 0.4 to 2.8 m up
    shop_u = s / 6.0 - np.floor(s / 6.0)
    shop = (z > 0.4) & (z < 2.8) & (shop_u > 0.12) & (shop_u < 0.88) & (
        cell(var.lattices[5], s / 6.0, 3.0) < 0.7)
    light = {"day": 1.0, "dusk": 0.5, "night": 0.12}[condition]
    glass = (0.35 * sky + 0.08) * light * (0.7 + 0.5 * noise(var.lattices[4], s, z))[:, None]
    lit = cell(var.lattices[5], col, floor) < (var.lit_share if condition != "day" else 0.0)
    glass = np.where(lit[:, None], np.array([0.95, 0.8, 0.5]) * (0.6 + 0.3 * cell(
        var.lattices[4], col, floor))[:, None], glass)
    out = np.where((win | shop)[:, None], glass, out)
    out = np.where(frame[:, None], out * 1.25, out)
    # vegetation in front of the lower floors: tree crowns as noise blobs, leaves as grain
    crown = fbm(var.lattices[2], s / 5.0, z / 4.0, 3)
    veg = (z < 9.0) & (z > 1.5) & (crown > 0.62 + 0.03 * (z - 1.5))
    leaf = (0.6 + 0.8 * noise(var.lattices[1], s * 6.0, z * 6.0))[:, None]
    green = np.array([0.22, 0.38, 0.14]) * leaf * {"day": 1.0, "dusk": 0.55, "night": 0.15}[
        condition]
    result: F64 = np.where(veg[:, None], green, out)
    return result


def _ground(var: Variety, p: F64, rgb: F64, street_x: F64, avenue_y: F64) -> F64:
    e, n = p[:, 0], p[:, 1]
    de = np.min(np.abs(e[:, None] - street_x[None, :]), axis=1)  # to the nearest street axis
    dn = np.min(np.abs(n[:, None] - avenue_y[None, :]), axis=1)
    road = (de < ROAD_HALF_M) | (dn < ROAD_HALF_M)
    walk = ~road & ((de < WALK_OUTER_M) | (dn < WALK_OUTER_M))
    fine = noise(var.lattices[4], e * 4.0, n * 4.0)
    patch = fbm(var.lattices[3], e / 6.0, n / 6.0, 3)
    asphalt = rgb * (0.9 + 0.2 * fine + 0.25 * (patch - 0.5))[:, None]
    # dashed lane lines 3.5 m off each street axis: 3 m dashes every 9 m, 0.15 m wide
    along = np.where(de < dn, n, e)
    across = np.where(de < dn, de, dn)
    dash = (np.abs(across - 3.5) < 0.075) & ((along / 9.0 - np.floor(along / 9.0)) < 0.33) & (
        np.minimum(de, dn) < ROAD_HALF_M) & (np.maximum(de, dn) > WALK_OUTER_M + 2.0)
    asphalt = np.where(dash[:, None], rgb * 2.6, asphalt)
    # paving: 0.6 m slabs, each its own tone, darker joints
    su, sv = e / 0.6, n / 0.6
    joint = ((su - np.floor(su)) < 0.05) | ((sv - np.floor(sv)) < 0.05)
    slab = rgb * (0.85 + 0.3 * cell(var.lattices[5], su, sv))[:, None]
    slab = np.where(joint[:, None], slab * 0.7, slab)
    # beyond the sidewalk: grass where the noise says so, gravel elsewhere
    grass = fbm(var.lattices[0], e / 8.0, n / 8.0, 3) > 0.5
    yard = np.where(grass[:, None], np.array([0.25, 0.42, 0.16]) * np.mean(rgb, 1)[:, None]
                    / 0.62 * (0.7 + 0.6 * fine)[:, None], rgb * (0.8 + 0.4 * fine)[:, None])
    out: F64 = np.where(road[:, None], asphalt, np.where(walk[:, None], slab, yard))
    return out


def _cars(var: Variety, obj: NDArray[np.int32], z: F64, col: F64, out: F64,
          condition: str) -> F64:
    """Cars (``dynamic_obstacle``): the body in its paint under the same shading, a band of
    dark glass round the upper third, dark wheels and sills at the bottom."""
    paint = var.car_paint[obj % len(var.car_paint)]
    car = np.isfinite(paint[:, 0])
    if not car.any():
        return out
    bottom, height = var.car_z[obj % len(var.car_z)].T
    rel = (z - bottom) / np.maximum(height, 1e-6)
    shade = col.mean(axis=1) / 0.267  # the simulator's car colour (0.6, 0.1, 0.1) lit
    body = paint * shade[:, None]
    light = {"day": 1.0, "dusk": 0.55, "night": 0.2}[condition]
    glass = np.array([0.1, 0.12, 0.15]) * light + 0.25 * body
    body = np.where(((rel > 0.6) & (rel < 0.93))[:, None], glass, body)
    body = np.where((rel < 0.22)[:, None], np.array([0.04, 0.04, 0.045]) * (0.5 + light), body)
    result: F64 = np.where(car[:, None], body, out)
    return result


def paint_surfaces(var: Variety, rgb: F32, depth: F32, ids: NDArray[np.int32], K: F64,
                   cam_enu: F64, enu_from_camera: F64, condition: str,
                   street_x: F64, avenue_y: F64) -> None:
    """Textures on scenery and objects, in place; the sky is left to ``sky_rgb``."""
    finite = np.isfinite(depth)
    v, u = np.nonzero(finite)
    z = depth[v, u].astype(np.float64)
    cam = np.column_stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z])
    p = cam_enu + cam @ enu_from_camera.T
    obj = ids[v, u]
    col = rgb[v, u].astype(np.float64)
    scen = obj < 0
    ground = scen & (p[:, 2] < 0.05)
    facade = scen & ~ground
    sky_col = np.broadcast_to((var.sky.top + var.sky.horizon) / 2.0, (int(facade.sum()), 3))
    out = col.copy()
    out[facade] = _facade(var, p[facade], col[facade], condition, sky_col)
    out[ground] = _ground(var, p[ground], col[ground], street_x, avenue_y)
    mine = ~scen
    grain = 0.94 + 0.12 * noise(var.lattices[4], u[mine] * 0.7, v[mine] * 0.7)
    out[mine] = col[mine] * (var.object_tone[obj[mine] % len(var.object_tone)] * grain)[:, None]
    out[mine] = _cars(var, obj[mine], p[mine, 2], col[mine], out[mine], condition)
    rgb[v, u] = np.clip(out, 0, 1).astype(np.float32)


def paint_pedestrians(var: Variety, rgb: F32, depth: F32, ids: NDArray[np.int32], K: F64,
                      cam_enu: F64, enu_from_camera: F64, condition: str) -> None:
    """Pedestrians as upright figures (legs, torso, head), depth-tested, in place; they take
    the pixels they cover from whatever was behind (depth and id too)."""
    h, w = depth.shape
    ped = var.pedestrians
    foot = np.column_stack([ped[:, 0], ped[:, 1], np.zeros(len(ped))])
    cam = (foot - cam_enu) @ enu_from_camera
    zc = cam[:, 2]
    light = {"day": 1.0, "dusk": 0.6, "night": 0.2}[condition]
    for k in np.nonzero((zc > 2.0) & (zc < 60.0))[0]:
        x_c, y_c, z_c = cam[k]
        u0 = K[0, 0] * x_c / z_c + K[0, 2]
        v_foot = K[1, 1] * y_c / z_c + K[1, 2]
        height_px = K[1, 1] * ped[k, 2] / z_c
        half_w = K[0, 0] * 0.22 / z_c
        if height_px < 6 or u0 + half_w < 0 or u0 - half_w >= w:
            continue
        parts = ((0.0, 0.47, 0.75, var.trousers[k]), (0.47, 0.85, 1.0, ped[k, 3:6]),
                 (0.86, 1.0, 0.45, np.array([0.75, 0.58, 0.45])))
        for lo, hi, wf, colour in parts:
            ya = round(v_foot - hi * height_px)
            yb = round(v_foot - lo * height_px)
            xa, xb = round(u0 - half_w * wf), round(u0 + half_w * wf)
            ya, yb, xa, xb = max(ya, 0), min(yb, h), max(xa, 0), min(xb + 1, w)
            if ya >= yb or xa >= xb:
                continue
            front = depth[ya:yb, xa:xb] > z_c
            region = rgb[ya:yb, xa:xb]
            region[front] = (colour * light).astype(np.float32)
            depth[ya:yb, xa:xb][front] = z_c
            ids[ya:yb, xa:xb][front] = -1


def develop(rgb: F32, var: Variety, rng: np.random.Generator) -> F32:
    """Per frame: white balance, exposure, gamma and vignetting."""
    h, w = rgb.shape[:2]
    gain = float(np.exp(rng.normal(0.0, 0.22)))
    gamma = float(rng.uniform(0.85, 1.15))
    yy, xx = np.mgrid[0:h, 0:w]
    r2 = ((xx - w / 2) / (w / 2)) ** 2 + ((yy - h / 2) / (h / 2)) ** 2
    vignette = 1.0 - float(rng.uniform(0.0, 0.3)) * r2 / 2.0
    out = np.clip(rgb * var.white_balance * gain, 0, 1) ** gamma * vignette[..., None]
    return out.astype(np.float32)
