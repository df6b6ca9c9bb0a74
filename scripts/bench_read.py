"""Benchmark: read the sensor streams of a 10-minute session without decoding images.

18,000 frame rows (30 FPS), 12,000 GNSS rows (20 Hz), 60,000 rows each of accel, gyro and mag
(100 Hz), 60,000 orientation rows; a native bundle and the same data as a GnssLogger log.
Usage: python scripts/bench_read.py [--json]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from hdmap.bundle.example import example_intrinsics, example_manifest
from hdmap.bundle.open import load_session
from hdmap.bundle.writer import write_csv, write_json

T0 = 1_780_000_000_000_000_000


def make_native(root: Path) -> None:
    root.mkdir()
    write_json(root / "manifest.json", example_manifest())
    write_json(root / "intrinsics.json", example_intrinsics())
    rng = np.random.default_rng(0)
    t_g = T0 + np.arange(12_000) * 50_000_000
    n = len(t_g)
    write_csv(root / "gnss.csv", {
        "t_ns": t_g.tolist(), "lat_deg": 51.04 + rng.uniform(0, 1e-3, n),
        "lon_deg": -114.07 + rng.uniform(0, 1e-3, n), "height_m": np.full(n, 1045.0),
        "h_acc_m": np.full(n, 4.0), "v_acc_m": np.full(n, 6.0), "speed_mps": np.full(n, 10.0),
        "bearing_deg": np.full(n, 90.0), "provider": ["GPS"] * n})
    t_i = T0 + np.arange(60_000) * 10_000_000
    q = rng.normal(size=(60_000, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    write_csv(root / "orientation.csv", {"t_ns": t_i.tolist(), "qw": q[:, 0], "qx": q[:, 1],
                                         "qy": q[:, 2], "qz": q[:, 3]})
    for name in ("accel", "gyro", "mag"):
        xyz = rng.normal(size=(60_000, 3))
        write_csv(root / f"{name}.csv", {"t_ns": t_i.tolist(), "x": xyz[:, 0], "y": xyz[:, 1],
                                         "z": xyz[:, 2]})
    t_f = T0 + np.arange(18_000) * 33_333_333
    write_csv(root / "frames.csv", {"t_ns": t_f.tolist(),
                                    "file": [f"frames/{i:06d}.jpg" for i in range(18_000)]})


def make_gnsslogger(path: Path) -> None:
    lines = ["# Header Description:", "# Version: v3.0.6.4",
             "# Fix,Provider,LatitudeDegrees,LongitudeDegrees,AltitudeMeters,SpeedMps,"
             "AccuracyMeters,BearingDegrees,UnixTimeMillis,SpeedAccuracyMps,"
             "BearingAccuracyDegrees,elapsedRealtimeNanos,VerticalAccuracyMeters",
             "# Accel,utcTimeMillis,elapsedRealtimeNanos,AccelXMps2,AccelYMps2,AccelZMps2",
             "# Gyro,utcTimeMillis,elapsedRealtimeNanos,GyroXRadPerSec,GyroYRadPerSec,"
             "GyroZRadPerSec",
             "# Mag,utcTimeMillis,elapsedRealtimeNanos,MagXMicroT,MagYMicroT,MagZMicroT",
             "# OrientationDeg,utcTimeMillis,elapsedRealtimeNanos,yawDeg,rollDeg,pitchDeg"]
    ms0 = T0 // 1_000_000
    for i in range(12_000):
        lines.append(f"Fix,GPS,51.04{i % 1000:03d},-114.07,1045.0,10.0,4.0,90.0,{ms0 + 50 * i},"
                     f"0.2,1.0,{i},6.0")
    for i in range(60_000):
        t = ms0 + 10 * i
        lines.append(f"Accel,{t},{i},0.1,0.2,9.8")
        lines.append(f"Gyro,{t},{i},0.01,0.02,0.03")
        lines.append(f"Mag,{t},{i},20.0,-5.0,40.0")
        lines.append(f"OrientationDeg,{t},{i},90.0,1.0,2.0")
    path.write_text("\n".join(lines) + "\n")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        native, log = Path(d) / "native", Path(d) / "gnss_log.txt"
        make_native(native)
        make_gnsslogger(log)
        out = {}
        for name, path in (("native_bundle_s", native), ("gnsslogger_log_s", log)):
            times = []
            for _ in range(a.repeats):
                t = time.perf_counter()
                s = load_session(path)
                times.append(time.perf_counter() - t)
            assert s.gnss is not None and len(s.gnss) == 12_000
            out[name] = round(min(times), 3)
    out["target_s"] = 1.0
    print(json.dumps(out) if a.json else "\n".join(f"{k:>18}: {v}" for k, v in out.items()))


if __name__ == "__main__":
    main()
