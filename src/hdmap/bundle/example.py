"""The small example bundle in ``tests/data/example_bundle`` (``scripts/make_example_bundle.py``).

A 3-second drive east along 4th Avenue SW, Calgary, at 10 m/s: 15 frames at 5 FPS (160x120
PNG), GNSS at 20 Hz, orientation at 50 Hz (a phone in landscape, top edge left, looking east,
heading relative to magnetic north), accelerometer, gyroscope and magnetometer at 50 Hz, OBD2
speed at 2 Hz. Deterministic: the same bytes every run.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from hdmap.bundle.writer import write_csv, write_frames, write_json
from hdmap.geo.frames import body_from_camera, declination_deg, true_from_magnetic
from hdmap.geo.geodesy import geodetic_from_enu
from hdmap.geo.rotations import quat_from_matrix

SESSION_ID = "5b0c8f9e-6f0e-4a53-9c1e-2f6d7f3b1a01"
T0_NS = 1_780_000_000_000_000_000  # 2026-05-28T20:26:40Z
ORIGIN_LLH = (51.0466, -114.0719, 1048.0)
SIZE = (160, 120)


def example_manifest(session_id: str = SESSION_ID, fmt: str = "native") -> dict[str, object]:
    sensors: dict[str, object] = {"format": fmt}
    if fmt == "native":
        sensors["orientation"] = {"convention": "quat_ned_from_body",
                                  "heading_reference": "magnetic"}
    return {
        "format": "hdmap-bundle", "format_version": 1, "session_id": session_id,
        "device": {"id": "example-phone-1", "model": "Pixel 7", "os": "Android 14",
                   "app_version": "hdmap-recorder 0.1.0"},
        "start_time_utc": "2026-05-28T20:26:40Z", "time_base": "unix_ns",
        "sensors": sensors,
        "camera": {"mount": "landscape_top_left", "clock_offset_ns": 0, "height_m": 1.4},
    }


def example_intrinsics() -> dict[str, object]:
    w, h = SIZE
    return {"width": w, "height": h, "fx": 140.0, "fy": 140.0, "cx": w / 2, "cy": h / 2,
            "distortion": {"model": "none", "coefficients": []}}


def _image(i: int) -> np.ndarray:
    w, h = SIZE
    img = np.zeros((h, w, 3), np.uint8)
    img[: h // 2] = (200, 160, 120)  # sky (BGR)
    img[h // 2:] = (90, 90, 90)  # road
    x = int(20 + 6 * i) % w
    cv2.rectangle(img, (x, 40), (x + 8, 80), (0, 140, 255), -1)  # an orange cone-ish box
    return img


def write_example_bundle(root: Path) -> Path:
    """Write the example bundle into ``root`` (created; must be empty or absent)."""
    root.mkdir(parents=True, exist_ok=True)
    write_json(root / "manifest.json", example_manifest())
    write_json(root / "intrinsics.json", example_intrinsics())
    speed, dur = 10.0, 3.0
    t_g = T0_NS + np.arange(0, int(dur * 20) + 1) * 50_000_000
    s = (t_g - T0_NS) / 1e9
    enu = np.column_stack([speed * s, np.zeros_like(s), np.zeros_like(s)])
    llh = geodetic_from_enu(enu, np.array(ORIGIN_LLH))
    n = len(t_g)
    write_csv(root / "gnss.csv", {
        "t_ns": t_g.tolist(), "lat_deg": llh[:, 0], "lon_deg": llh[:, 1], "height_m": llh[:, 2],
        "h_acc_m": np.full(n, 3.5), "v_acc_m": np.full(n, 5.0), "speed_mps": np.full(n, speed),
        "bearing_deg": np.full(n, 90.0), "provider": ["GPS"] * n,
    }, formats={"lat_deg": "%.9f", "lon_deg": "%.9f", "height_m": "%.3f"})
    # camera looks east: columns are image right = south, image down = down, optical axis = east
    ned_from_camera_true = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
    ned_from_body_true = ned_from_camera_true @ body_from_camera("landscape_top_left").T
    mid = np.median(llh, axis=0)  # the place hdmap.pipeline.poses evaluates the model at
    decl = declination_deg(float(mid[0]), float(mid[1]), float(mid[2]),
                           when=np.datetime64(T0_NS, "ns").astype("M8[D]").item())
    ned_from_body_mag = true_from_magnetic(decl).T @ ned_from_body_true
    t_o = T0_NS + np.arange(0, int(dur * 50) + 1) * 20_000_000
    q = np.tile(quat_from_matrix(ned_from_body_mag), (len(t_o), 1))
    write_csv(root / "orientation.csv", {"t_ns": t_o.tolist(), "qw": q[:, 0], "qx": q[:, 1],
                                         "qy": q[:, 2], "qz": q[:, 3]},
              formats={c: "%.12f" for c in ("qw", "qx", "qy", "qz")})
    m = len(t_o)
    gravity_body = ned_from_body_true.T @ np.array([0.0, 0.0, -9.80665])  # specific force
    field_body = ned_from_body_mag.T @ np.array([17.0, 0.0, 52.0])
    for name, vec in (("accel", gravity_body), ("gyro", np.zeros(3)), ("mag", field_body)):
        xyz = np.tile(vec, (m, 1))
        write_csv(root / f"{name}.csv", {"t_ns": t_o.tolist(), "x": xyz[:, 0], "y": xyz[:, 1],
                                         "z": xyz[:, 2]})
    t_obd = T0_NS + np.arange(0, int(dur * 2) + 1) * 500_000_000
    write_csv(root / "obd.csv", {"t_ns": t_obd.tolist(), "speed_mps": np.full(len(t_obd), speed)})
    t_f = T0_NS + 100_000_000 + np.arange(15) * 200_000_000
    write_frames(root, t_f, [_image(i) for i in range(15)])
    return root
