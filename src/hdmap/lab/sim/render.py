"""Z-buffered rasteriser of the simulated world: RGB, per-pixel metric depth (camera-frame Z,
metres) and per-pixel landmark id, with flat shading, day / dusk / night and weather.

Pixel (u, v) is sampled at its integer coordinates, the convention of
``hdmap.geo.camera_from_pixel``; depth is interpolated perspective-correctly (1/Z linear in
the image), so a pixel's depth is the Z of the surface point its ray hits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import NDArray

from hdmap.lab.sim import texture
from hdmap.lab.sim.world import World

F64 = NDArray[np.float64]
CONDITIONS = ("day", "dusk", "night")
WEATHER = ("clear", "fog", "rain")
STYLES = ("plain", "varied")  # varied: hdmap.lab.sim.texture
SUN_ENU = np.array([0.35, -0.5, 0.79]) / np.linalg.norm([0.35, -0.5, 0.79])


@dataclass(frozen=True, slots=True)
class Mesh:
    """Triangles in world ENU: vertices (V, 3), triangles (T, 3), base colour (T, 3),
    outward normal (T, 3), landmark index into ``World.after`` (T,) (-1 for scenery)."""

    vertices: F64
    triangles: NDArray[np.int32]
    rgb: F64
    normal: F64
    obj: NDArray[np.int32]


@dataclass(frozen=True, slots=True)
class Look:
    """How a session looks: light, weather, and ``style``: ``plain`` (flat-shaded boxes under
    a smooth sky) or ``varied`` (textures, windows, clouds, pedestrians, exposure:
    ``hdmap.lab.sim.texture``)."""

    condition: str = "day"
    weather: str = "clear"
    style: str = "plain"


def build_mesh(world: World) -> Mesh:
    verts: list[F64] = []
    tris: list[tuple[int, int, int]] = []
    rgb: list[tuple[float, float, float]] = []
    nrm: list[F64] = []
    obj: list[int] = []
    for box, idx in world.solids():
        c, h = np.array(box.centre), np.array(box.half)
        flat = h[2] == 0.0
        for k in range(3):
            for s in (1.0, -1.0):
                if (flat and k != 2) or (flat and s < 0) or (k == 2 and s < 0 and idx < 0):
                    continue
                a, b = (k + 1) % 3, (k + 2) % 3
                ea, eb, ek = np.eye(3)[a], np.eye(3)[b], np.eye(3)[k]
                base = c + s * h[k] * ek
                quad = [base - h[a] * ea - h[b] * eb, base + h[a] * ea - h[b] * eb,
                        base + h[a] * ea + h[b] * eb, base - h[a] * ea + h[b] * eb]
                if s < 0:
                    quad = quad[::-1]
                n0 = len(verts)
                verts.extend(quad)
                for t in ((n0, n0 + 1, n0 + 2), (n0, n0 + 2, n0 + 3)):
                    tris.append(t)
                    rgb.append(box.rgb)
                    nrm.append(s * ek)
                    obj.append(idx)
    return Mesh(np.array(verts), np.array(tris, dtype=np.int32), np.array(rgb),
                np.array(nrm), np.array(obj, dtype=np.int32))


def shade(mesh: Mesh, look: Look) -> NDArray[np.float32]:
    """Per-triangle colour under the session's light (flat Lambert + ambient)."""
    lam = np.clip(mesh.normal @ SUN_ENU, 0.0, 1.0)
    amb, sun = {"day": (0.45, 0.6), "dusk": (0.35, 0.35), "night": (0.12, 0.0)}[look.condition]
    tint = {"day": (1.0, 1.0, 1.0), "dusk": (1.0, 0.8, 0.65), "night": (0.7, 0.75, 1.0)}
    col = mesh.rgb * (amb + sun * lam)[:, None] * np.array(tint[look.condition])
    return np.clip(col, 0.0, 1.0).astype(np.float32)


@dataclass(slots=True)
class Frame:
    """One rendered frame: ``bgr`` (H, W, 3) uint8, ``depth_m`` (H, W) float32 (``inf`` for
    sky), ``object_index`` (H, W) int32 into ``World.after`` (-1 none), and ``area_px`` per
    landmark: pixels it covers on screen ignoring occlusion (for visible fractions)."""

    bgr: NDArray[np.uint8]
    depth_m: NDArray[np.float32]
    object_index: NDArray[np.int32]
    area_px: NDArray[np.int32]


class Renderer:
    """Renders one world at ``width`` x ``height`` with intrinsics ``K``."""

    def __init__(self, world: World, K: F64, width: int, height: int, look: Look = Look(),
                 seed: int = 0) -> None:
        self.mesh = build_mesh(world)
        self.colours = shade(self.mesh, look)
        self.n_obj = len(world.after)
        self.K, self.width, self.height, self.look = np.asarray(K, float), width, height, look
        self.rng = np.random.default_rng(seed)
        if look.style not in STYLES:
            raise ValueError(f"style {look.style!r}: one of {', '.join(STYLES)}")
        self.streets = (np.asarray(world.street_x, float), np.asarray(world.avenue_y, float))
        objects = tuple((lm.cls, lm.box.centre[2] - lm.box.half[2], 2.0 * lm.box.half[2])
                        for lm in world.after)
        self.variety = texture.draw_variety(
            np.random.default_rng([seed, 19]), look.condition, self.n_obj,
            *self.streets, objects) if look.style == "varied" else None

    def render(self, cam_enu: F64, enu_from_camera: F64, near_m: float = 0.1,
               far_m: float = 400.0) -> Frame:
        h, w = self.height, self.width
        v_cam = (self.mesh.vertices - cam_enu) @ enu_from_camera
        rgb = np.zeros((h, w, 3), np.float32)
        depth = np.full((h, w), np.inf, np.float32)
        ids = np.full((h, w), -1, np.int32)
        area = np.zeros(self.n_obj, np.int32)
        k = self.K
        _raster(np.ascontiguousarray(v_cam), self.mesh.triangles, self.colours, self.mesh.obj,
                k[0, 0], k[1, 1], k[0, 2], k[1, 2], near_m, far_m, rgb, depth, ids, area)
        if self.variety is not None:
            args = (k, np.asarray(cam_enu, float), np.asarray(enu_from_camera, float),
                    self.look.condition)
            texture.paint_surfaces(self.variety, rgb, depth, ids, *args, *self.streets)
            texture.paint_pedestrians(self.variety, rgb, depth, ids, *args)
        return Frame(self._finish(rgb, depth, enu_from_camera), depth, ids, area)

    def _finish(self, rgb: NDArray[np.float32], depth: NDArray[np.float32],
                enu_from_camera: F64) -> NDArray[np.uint8]:
        h, w = self.height, self.width
        sky = ~np.isfinite(depth)
        # sky brightens towards the horizon: elevation of each row's ray
        v = np.arange(h, dtype=np.float32)
        up = enu_from_camera[2]  # z (up) component of camera axes
        elev = (up[1] * (v - self.K[1, 2]) / self.K[1, 1] + up[2])[:, None]
        top = {"day": (0.45, 0.65, 0.95), "dusk": (0.35, 0.3, 0.5), "night": (0.02, 0.03, 0.07)}
        hor = {"day": (0.8, 0.88, 0.97), "dusk": (0.95, 0.6, 0.4), "night": (0.08, 0.08, 0.1)}
        a = np.clip(elev * 2.5, 0, 1)[..., None]
        sky_rgb = (1 - a) * np.array(hor[self.look.condition]) + a * np.array(
            top[self.look.condition])
        rgb = np.where(sky[..., None], np.broadcast_to(sky_rgb, (h, w, 3)), rgb).astype(np.float32)
        if self.variety is not None:
            vv, uu = np.nonzero(sky)
            rays = np.column_stack([(uu - self.K[0, 2]) / self.K[0, 0],
                                    (vv - self.K[1, 2]) / self.K[1, 1], np.ones(len(uu))])
            rgb[vv, uu] = texture.sky_rgb(self.variety, rays @ np.asarray(enu_from_camera).T)
        z = np.where(sky, 1e4, depth)[..., None]
        if self.look.condition == "night":  # headlights: the road ahead, falling with distance
            lit = 1.0 / (1.0 + (z / 14.0) ** 2)
            rgb = (rgb * (1.0 + 3.0 * lit) + 0.08 * lit).astype(np.float32)
        if self.look.weather in ("fog", "rain"):
            vis = 90.0 if self.look.weather == "fog" else 250.0
            f = np.exp(-z / vis)
            rgb = rgb * f + (1 - f) * np.array((0.7, 0.72, 0.75)) * (
                0.25 if self.look.condition == "night" else 1.0)
        if self.look.weather == "rain":
            streak = self.rng.random((h, w)) < 0.004
            rgb[streak] = rgb[streak] * 0.5 + 0.45
        if self.variety is not None:
            rgb = texture.develop(rgb, self.variety, self.rng)
            rgb = rgb + self.rng.normal(0, 0.012, (h, w, 3)).astype(np.float32)
        rgb = rgb + self.rng.normal(0, 0.01, (h, w, 1)).astype(np.float32)
        out = np.clip(rgb * 255.0 + 0.5, 0, 255).astype(np.uint8)
        return np.ascontiguousarray(out[..., ::-1])


@njit(cache=True, nogil=True)
def _raster(v: F64, tris: NDArray[np.int32], col: NDArray[np.float32],
            obj: NDArray[np.int32], fx: float, fy: float, cx: float, cy: float,
            near: float, far: float, rgb: NDArray[np.float32], depth: NDArray[np.float32],
            ids: NDArray[np.int32], area: NDArray[np.int32]) -> None:  # pragma: no cover
    h, w = depth.shape
    poly = np.empty((4, 3))
    for t in range(tris.shape[0]):
        a, b, c = tris[t, 0], tris[t, 1], tris[t, 2]
        za, zb, zc = v[a, 2], v[b, 2], v[c, 2]
        if (za < near and zb < near and zc < near) or (za > far and zb > far and zc > far):
            continue
        # back-face culling: outward normal pointing away from the camera
        e1 = v[b] - v[a]
        e2 = v[c] - v[a]
        nx = e1[1] * e2[2] - e1[2] * e2[1]
        ny = e1[2] * e2[0] - e1[0] * e2[2]
        nz = e1[0] * e2[1] - e1[1] * e2[0]
        if nx * v[a, 0] + ny * v[a, 1] + nz * v[a, 2] >= 0.0:
            continue
        # clip against the near plane (Sutherland-Hodgman, one plane)
        m = 0
        for i in range(3):
            p = v[tris[t, i]]
            q = v[tris[t, (i + 1) % 3]]
            pin, qin = p[2] >= near, q[2] >= near
            if pin:
                poly[m] = p
                m += 1
            if pin != qin:
                s = (near - p[2]) / (q[2] - p[2])
                poly[m] = p + s * (q - p)
                m += 1
        for k in range(1, m - 1):
            _fill(poly[0], poly[k], poly[k + 1], col[t], obj[t], fx, fy, cx, cy, rgb, depth,
                  ids, area, h, w)


@njit(cache=True, nogil=True, inline="always")
def _fill(p0: F64, p1: F64, p2: F64, colour: NDArray[np.float32], oid: int, fx: float,
          fy: float, cx: float, cy: float, rgb: NDArray[np.float32],
          depth: NDArray[np.float32], ids: NDArray[np.int32], area: NDArray[np.int32],
          h: int, w: int) -> None:  # pragma: no cover
    u0, v0 = fx * p0[0] / p0[2] + cx, fy * p0[1] / p0[2] + cy
    u1, v1 = fx * p1[0] / p1[2] + cx, fy * p1[1] / p1[2] + cy
    u2, v2 = fx * p2[0] / p2[2] + cx, fy * p2[1] / p2[2] + cy
    den = (u1 - u0) * (v2 - v0) - (u2 - u0) * (v1 - v0)
    if den == 0.0:
        return
    x0 = max(int(np.ceil(min(u0, u1, u2))), 0)
    x1 = min(int(np.floor(max(u0, u1, u2))), w - 1)
    y0 = max(int(np.ceil(min(v0, v1, v2))), 0)
    y1 = min(int(np.floor(max(v0, v1, v2))), h - 1)
    iz0, iz1, iz2 = 1.0 / p0[2], 1.0 / p1[2], 1.0 / p2[2]
    inv = 1.0 / den
    for y in range(y0, y1 + 1):
        for x in range(x0, x1 + 1):
            b1 = ((x - u0) * (v2 - v0) - (u2 - u0) * (y - v0)) * inv
            b2 = ((u1 - u0) * (y - v0) - (x - u0) * (v1 - v0)) * inv
            b0 = 1.0 - b1 - b2
            if b0 < 0.0 or b1 < 0.0 or b2 < 0.0:
                continue
            z = 1.0 / (b0 * iz0 + b1 * iz1 + b2 * iz2)
            if oid >= 0:
                area[oid] += 1
            if z < depth[y, x]:
                depth[y, x] = z
                ids[y, x] = oid
                rgb[y, x, 0] = colour[0]
                rgb[y, x, 1] = colour[1]
                rgb[y, x, 2] = colour[2]
