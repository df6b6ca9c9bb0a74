"""Readers on real GnssLogger logs and on Sensor Logger exports written per the app's docs."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from hdmap.bundle.inspect import stream_stats
from hdmap.bundle.open import ReadOptions, load_session
from hdmap.bundle.validate import validate
from tests.helpers import edit_json


def test_pixel6_streams(real_data: Path) -> None:
    s = load_session(real_data / "gnsslogger" / "pixel6.txt")
    st = stream_stats(s)["streams"]
    assert st["gnss"]["rows"] == 243
    assert st["gnss"]["providers"] == {"GPS": 94, "FLP": 95, "NLP": 54}
    assert st["orientation"]["rows"] == 10
    assert s.attitude is not None and s.attitude.convention == "android_orientation_deg"
    assert s.attitude.heading_reference == "magnetic"
    # OrientationDeg row yawDeg 229, rollDeg 1, pitchDeg 0 -> stored as azimuth, pitch, roll
    first = np.flatnonzero(s.attitude.t_ns == 1699400633245000000)
    assert first.size == 1
    assert s.attitude.values[first[0]].tolist() == [229.0, 0.0, 1.0]
    assert s.gnss is not None
    gps = s.gnss.preferred(("GPS",))
    assert len(gps) == 94 and set(gps.provider) == {"GPS"}
    assert gps.lat_deg[0] == pytest.approx(37.4265079783)
    assert gps.t_ns[0] == 1699400582000000000
    assert st["accel"]["rows"] == 10 and s.accel is not None and s.accel.unit == "m/s^2"


def test_provider_preference_is_configurable(real_data: Path) -> None:
    s = load_session(real_data / "gnsslogger" / "pixel6.txt")
    assert s.gnss is not None
    assert set(s.gnss.preferred(("FLP", "GPS")).provider) == {"FLP"}
    assert set(s.gnss.preferred(("NLP",)).provider) == {"NLP"}
    assert set(s.gnss.preferred(("BOGUS",)).provider) == {"FLP"}  # alphabetical fallback


def test_all_sensors_one_row_each(real_data: Path) -> None:
    s = load_session(real_data / "gnsslogger" / "all_sensors.txt")
    st = stream_stats(s)["streams"]
    assert {k: v["rows"] for k, v in st.items()} == {
        "orientation": 1, "accel": 1, "gyro": 1, "mag": 1}
    assert s.accel is not None and s.accel.xyz[0].tolist() == pytest.approx(
        [0.17288144, 0.44925246, 9.886545])  # calibrated Accel wins over UncalAccel


def _v14_log() -> str:
    return "\n".join([
        "# Header Description:",
        "# Version: v1.4.0.0 Platform: 7.0",
        "# Fix,Provider,Latitude,Longitude,Altitude,Speed,Accuracy,(UTC)TimeInMs",
        "Fix,gps,51.0466,-114.0719,1048.0,0.0,4.0,1500000000000",
        "Fix,gps,51.0467,-114.0719,1048.0,0.0,4.0,1500000001000",
        "Fix,gps,51.04x8,-114.0719,1048.0,0.0,4.0,1500000002000",
        "Fix,gps,51.0469,-114.0719",
        "Fix,network,51.0470,-114.0719,1048.0,0.0,25.0,1500000003000",
        "",
    ])


def test_v14_header_and_damaged_rows(tmp_path: Path) -> None:
    p = tmp_path / "gnss_log_v14.txt"
    p.write_text(_v14_log())
    s = load_session(p)
    assert s.gnss is not None
    assert len(s.gnss) == 3 and s.gnss.skipped == 2
    assert s.gnss.t_ns.tolist()[:2] == [1500000000000000000, 1500000001000000000]
    damaged = [x for x in s.problems if x.code == "gnsslogger.damaged_row"]
    assert [x.row for x in damaged] == [6, 7] and all(x.severity == "warning" for x in damaged)
    st = stream_stats(s)["streams"]["gnss"]
    assert st["skipped"] == 2 and st["providers"] == {"gps": 2, "network": 1}


def test_damaged_real_row_is_skipped_and_counted(tmp_path: Path, real_data: Path) -> None:
    text = (real_data / "gnsslogger" / "pixel6.txt").read_text().splitlines()
    i = next(k for k, line in enumerate(text) if line.startswith("Fix,GPS"))
    text[i] = text[i].replace("37.42", "3#.42", 1)
    p = tmp_path / "damaged.txt"
    p.write_text("\n".join(text) + "\n")
    report, s = validate(p)
    assert s is not None and s.gnss is not None
    assert len(s.gnss) == 242 and s.gnss.skipped == 1
    assert report.ok  # a warning, not an error
    assert any(x.code == "gnsslogger.damaged_row" and x.row == i + 1 for x in report.problems)


def _gnsslogger_bundle(root: Path, real_data: Path, example: Path) -> Path:
    """A bundle: the real pixel6 log + intrinsics + frames timed inside its FLP span."""
    root.mkdir()
    shutil.copy(real_data / "gnsslogger" / "pixel6.txt", root / "gnss_log.txt")
    shutil.copy(example / "intrinsics.json", root / "intrinsics.json")
    manifest = json.loads((example / "manifest.json").read_text())
    manifest["sensors"] = {"format": "gnsslogger", "path": "gnss_log.txt"}
    (root / "manifest.json").write_text(json.dumps(manifest))
    (root / "frames").mkdir()
    rows = ["t_ns,file"]
    for k in range(5):
        name = f"frames/{k:06d}.png"
        shutil.copy(example / f"frames/{k:06d}.png", root / name)
        rows.append(f"{1699400640000000000 + k * 33_333_333},{name}")
    (root / "frames.csv").write_text("\n".join(rows) + "\n")
    return root


def test_gnsslogger_bundle_is_valid(tmp_path: Path, real_data: Path, bundle: Path) -> None:
    b = _gnsslogger_bundle(tmp_path / "gl", real_data, bundle)
    report, s = validate(b, ReadOptions(gnss_provider_preference=("FLP",), max_gnss_gap_s=10))
    assert report.ok, [str(p) for p in report.problems if p.severity == "error"]
    assert s is not None and s.source == "gnsslogger" and s.frames is not None
    assert len(s.frames) == 5 and s.gnss is not None and len(s.gnss) == 243


def test_gnsslogger_bundle_with_missing_log(tmp_path: Path, real_data: Path,
                                            bundle: Path) -> None:
    b = _gnsslogger_bundle(tmp_path / "gl", real_data, bundle)
    edit_json(b / "manifest.json", sensors__path="other.txt")
    codes = {p.code for p in validate(b)[0].problems}
    assert "bundle.missing_file" in codes and "bundle.unknown_file" in codes


def write_sensorlogger(root: Path, platform: str = "android") -> Path:
    """A Sensor Logger export as the app documents it (UNITS.md, COORDINATES.md)."""
    root.mkdir(parents=True)
    t0 = 1_700_000_000_000_000_000
    (root / "Metadata.csv").write_text(
        "version,device name,recording epoch time,recording time,platform,appVersion\n"
        f"3,Pixel 7,{t0 // 1_000_000},2023-11-14_22-13-20,{platform},1.30.0\n")
    loc = ["time,seconds_elapsed,bearingAccuracy,speedAccuracy,verticalAccuracy,"
           "horizontalAccuracy,speed,bearing,altitude,longitude,latitude"]
    for k in range(11):
        t = t0 + k * 100_000_000
        loc.append(f"{t},{k / 10},-1,0.5,3.0,{'-1' if k == 3 else '4.5'},8.0,90.0,1050.0,"
                   f"{-114.0719 + k * 1e-5:.7f},51.0466")
    (root / "Location.csv").write_text("\n".join(loc) + "\n")
    ori = ["time,seconds_elapsed,qz,qy,qx,qw,roll,pitch,yaw"]
    for k in range(21):
        ori.append(f"{t0 + k * 50_000_000},{k / 20},0.0,0.0,0.0,1.0,0.0,0.0,0.0")
    (root / "Orientation.csv").write_text("\n".join(ori) + "\n")
    acc = ["time,seconds_elapsed,z,y,x"] + [
        f"{t0 + k * 10_000_000},{k / 100},9.81,0.0,0.1" for k in range(101)]
    (root / "TotalAcceleration.csv").write_text("\n".join(acc) + "\n")
    (root / "Camera").mkdir()
    _ok, buf = cv2.imencode(".jpg", np.full((120, 160, 3), 128, np.uint8))
    for k in range(3):
        (root / "Camera" / f"{t0 // 1_000_000 + 200 + k * 300}.jpg").write_bytes(buf.tobytes())
    return root


def test_sensorlogger_export(tmp_path: Path) -> None:
    s = load_session(write_sensorlogger(tmp_path / "sl"))
    assert s.source == "sensorlogger"
    assert s.gnss is not None and len(s.gnss) == 11
    assert np.isnan(s.gnss.h_acc_m[3]) and s.gnss.h_acc_m[0] == 4.5  # negative = invalid
    assert (s.gnss.bearing_deg == 90.0).all()  # bearingAccuracy -1 must not leak into bearing
    assert s.gnss.height_m[0] == 1050.0 and s.gnss.t_ns[1] == 1_700_000_000_100_000_000
    assert s.attitude is not None and s.attitude.convention == "quat_enu_from_body"
    assert s.attitude.heading_reference == "magnetic"
    assert s.attitude.values[0].tolist() == [1.0, 0.0, 0.0, 0.0]  # (w, x, y, z) reordered
    assert s.accel is not None and s.accel.xyz[0].tolist() == [0.1, 0.0, 9.81]


def test_sensorlogger_ios_is_true_north_nwu(tmp_path: Path) -> None:
    s = load_session(write_sensorlogger(tmp_path / "sl", platform="ios"))
    assert s.attitude is not None and s.attitude.convention == "quat_nwu_from_body"
    assert s.attitude.heading_reference == "true"


def sensorlogger_bundle(root: Path, bundle: Path, **intrinsics: float) -> Path:
    """A bundle around a Sensor Logger export in ``root / "sensorlogger"``: the example
    bundle's manifest naming it, and its intrinsics (with ``intrinsics`` changed)."""
    k = json.loads((bundle / "intrinsics.json").read_text())
    (root / "intrinsics.json").write_text(json.dumps({**k, **intrinsics}))
    manifest = json.loads((bundle / "manifest.json").read_text())
    manifest["sensors"] = {"format": "sensorlogger", "path": "sensorlogger"}
    (root / "manifest.json").write_text(json.dumps(manifest))
    return root


def test_sensorlogger_bundle_uses_camera_folder(tmp_path: Path, bundle: Path) -> None:
    root = tmp_path / "slb"
    write_sensorlogger(root / "sensorlogger")
    report, s = validate(sensorlogger_bundle(root, bundle))
    assert report.ok, [str(p) for p in report.problems]
    assert s is not None and s.frames is not None and len(s.frames) == 3
    assert s.frames.t_ns[0] == 1_700_000_000_200_000_000  # file name: epoch milliseconds


def test_camera_clock_offset_applies(bundle: Path) -> None:
    edit_json(bundle / "manifest.json", camera__clock_offset_ns=5_000_000)
    s = load_session(bundle)
    assert s.frames is not None and s.frames.t_ns[0] == 1780000000105000000


def test_sensorlogger_bundle_with_camera_video(tmp_path: Path, bundle: Path) -> None:
    """Issue #27 item 4: Sensor Logger's Camera in Video mode, as awesome-sensor-logger's
    VIDEO.md documents the export: ``<epoch_ms>.mp4``, the name the first frame's Unix time,
    frame k at name + (its time - the first's), on the clock of the CSVs' ``time`` column.
    A hand-made export of that layout (OpenCV's MP4 at 10 fps, 12 frames)."""
    from tests.mp4_build import write_video

    root = tmp_path / "slv"
    export = write_sensorlogger(root / "sensorlogger")
    shutil.rmtree(export / "Camera")  # Video mode: no stills
    (export / "Camera").mkdir()
    first_ms = 1_700_000_000_000 + 150
    write_video(export / "Camera" / f"{first_ms}.mp4", 12, fps=10.0, size=(160, 120))
    report, s = validate(sensorlogger_bundle(root, bundle, fx=150.0, fy=150.0))
    assert report.ok, [str(p) for p in report.problems]
    assert s is not None and s.frames is not None and len(s.frames) == 12
    assert s.frames.video == f"sensorlogger/Camera/{first_ms}.mp4"
    np.testing.assert_array_equal(s.frames.frame_index, np.arange(12))
    want = first_ms * 1_000_000 + np.arange(12) * 100_000_000
    assert np.abs(s.frames.t_ns - want).max() < 1_000_000  # the MP4's timescale rounds
    assert s.frames.t_ns[0] == first_ms * 1_000_000
    assert s.frames.image(11).shape == (120, 160, 3)
    said = [p for p in report.problems if p.code == "frames.video_time_from_name"]
    assert said and said[0].severity == "warning" and "0.7 s" in said[0].message
    # the manifest's clock offset moves the video's frames like any other
    edit_json(root / "manifest.json", camera__clock_offset_ns=700_000_000)
    moved = load_session(root)
    assert moved.frames is not None and moved.frames.t_ns[0] == first_ms * 1_000_000 + 7 * 10**8
    # two videos in one export: refused, not one picked
    write_video(export / "Camera" / f"{first_ms + 5000}.mp4", 3, fps=10.0, size=(160, 120))
    report, _ = validate(root)
    assert not report.ok
    assert "2 Sensor Logger videos" in next(p.message for p in report.problems
                                            if p.code == "frames.video_unreadable")
    # one that is no MP4: refused with the video's code, not an import.* one
    for extra in (export / "Camera").glob("*.mp4"):
        extra.unlink()
    (export / "Camera" / f"{first_ms}.mp4").write_bytes(b"not a video")
    report, _ = validate(root)
    assert "frames.video_unreadable" in {p.code for p in report.problems}
    assert not any(p.code.startswith("import.") for p in report.problems)
