"""``hdmap import`` of geotagged photo folders: real iPhone photos checked against exiftool,
hand-made EXIF (piexif writes the EXIF 2.3 IFDs as the specification lays them out) checked
against known answers, exiftool and mapillary_tools, and the refusals."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from datetime import UTC, datetime
from pathlib import Path

import cv2
import numpy as np
import piexif
import pytest
from pyproj import Geod

from hdmap.bundle.importers import import_recording
from hdmap.bundle.importers.exif import read_photo
from hdmap.bundle.validate import read_session, validate
from hdmap.errors import BundleError
from hdmap.pipeline.poses import frame_poses

EXIFTOOL = shutil.which("exiftool")
needs_exiftool = pytest.mark.skipif(EXIFTOOL is None, reason="exiftool not installed "
                                    "(apt-get install libimage-exiftool-perl)")


def exiftool_json(*files: Path) -> list[dict[str, object]]:
    assert EXIFTOOL is not None
    out = subprocess.run([EXIFTOOL, "-j", "-n", "-api", "QuickTimeUTC", *map(str, files)],
                         capture_output=True, text=True, check=True, timeout=60)
    return list(json.loads(out.stdout))


def rational(x: float, den: int = 10_000_000) -> tuple[int, int]:
    return round(x * den), den


def dms(deg: float) -> tuple[tuple[int, int], ...]:
    d = int(deg)
    m = int((deg - d) * 60)
    s = (deg - d - m / 60) * 3600
    return (d, 1), (m, 1), rational(s, 100_000)


def make_photo(path: Path, lat: float, lon: float, local: str, subsec: str = "",
               offset: str | None = None, direction: tuple[float, str] | None = None,
               gps_time: datetime | None = None, size: tuple[int, int] = (64, 48)) -> Path:
    """A small JPEG with the EXIF a phone writes."""
    ok, buf = cv2.imencode(".jpg", np.full((size[1], size[0], 3), 128, np.uint8))
    assert ok
    path.write_bytes(buf.tobytes())
    exif: dict[int, object] = {piexif.ExifIFD.DateTimeOriginal: local.encode(),
                               piexif.ExifIFD.FocalLength: (43, 10),
                               piexif.ExifIFD.FocalLengthIn35mmFilm: 28,
                               piexif.ExifIFD.PixelXDimension: size[0],
                               piexif.ExifIFD.PixelYDimension: size[1]}
    if subsec:
        exif[piexif.ExifIFD.SubSecTimeOriginal] = subsec.encode()
    if offset:
        exif[piexif.ExifIFD.OffsetTimeOriginal] = offset.encode()
    gps: dict[int, object] = {
        piexif.GPSIFD.GPSLatitudeRef: b"N" if lat >= 0 else b"S",
        piexif.GPSIFD.GPSLatitude: dms(abs(lat)),
        piexif.GPSIFD.GPSLongitudeRef: b"E" if lon >= 0 else b"W",
        piexif.GPSIFD.GPSLongitude: dms(abs(lon)),
        piexif.GPSIFD.GPSAltitudeRef: 0, piexif.GPSIFD.GPSAltitude: (10485, 10),
        piexif.GPSIFD.GPSHPositioningError: (35, 10),
    }
    if direction is not None:
        gps[piexif.GPSIFD.GPSImgDirection] = rational(direction[0], 100)
        gps[piexif.GPSIFD.GPSImgDirectionRef] = direction[1].encode()
    if gps_time is not None:
        gps[piexif.GPSIFD.GPSDateStamp] = gps_time.strftime("%Y:%m:%d").encode()
        gps[piexif.GPSIFD.GPSTimeStamp] = ((gps_time.hour, 1), (gps_time.minute, 1),
                                           (gps_time.second, 1))
    piexif.insert(piexif.dump({"0th": {piexif.ImageIFD.Make: b"Google",
                                       piexif.ImageIFD.Model: b"Pixel 7"},
                               "Exif": exif, "GPS": gps}), str(path))
    return path


def ns(text: str) -> int:
    dt = datetime.fromisoformat(text).astimezone(UTC)
    return int(dt.timestamp()) * 10**9 + dt.microsecond * 1000


@pytest.fixture
def drive(tmp_path: Path) -> Path:
    """Four photos 1 s apart driving north-east in Calgary (southern and western refs are
    tested below); the local clock is UTC-6 with sub-seconds."""
    folder = tmp_path / "photos"
    folder.mkdir()
    for i in range(4):
        make_photo(folder / f"IMG_{3 - i:04d}.jpg", 51.0466 + i * 1e-4, -114.0719 + i * 1e-4,
                   f"2026:05:28 14:26:4{i}", subsec="250", offset="-06:00")
    return folder


def test_real_berlin_photos_match_exiftool(real_data: Path, tmp_path: Path) -> None:
    src = real_data / "phone-photos"
    report = import_recording([src], tmp_path / "b")
    assert report.ok
    session = read_session(tmp_path / "b")
    assert session.gnss is not None and session.frames is not None
    codes = {p.code for p in report.problems}
    assert {"import.intrinsics_from_exif", "import.height_above_msl",
            "import.level_mount"} <= codes
    assert "import.accuracy_from_dop" not in codes  # the app's MAPGPSAccuracyMeters is read
    # known answers (exiftool -n, and the Mapillary app's MAPCaptureTime, UTC)
    np.testing.assert_allclose(session.gnss.lat_deg, [52.5189166666667, 52.518925,
                                                      52.5190472222222], atol=1e-7)
    np.testing.assert_allclose(session.gnss.lon_deg, [13.4002944444444, 13.4003888888889,
                                                      13.4004472222222], atol=1e-7)
    assert session.gnss.t_ns.tolist() == [ns("2014-05-26T12:56:02.384+00:00"),
                                          ns("2014-05-26T12:56:11.489+00:00"),
                                          ns("2014-05-26T12:56:30.953+00:00")]
    # MAPGPSAccuracyMeters "5.000000" (the phone's accuracy), not GPSDOP 5 x 5 m
    np.testing.assert_allclose(session.gnss.h_acc_m, 5.0)
    k = session.intrinsics
    assert k is not None and (k.width, k.height) == (3264, 2448)
    assert k.fx == pytest.approx(35 * np.hypot(3264, 2448) / np.hypot(36, 24))
    fp = frame_poses(session, ("exif",), 2.0)
    fwd = fp.ned_from_camera[:, :, 2]
    heading = np.degrees(np.arctan2(fwd[:, 1], fwd[:, 0]))
    np.testing.assert_allclose(heading, [54.74463, 60.50159, 61.76562], atol=1e-6)
    np.testing.assert_allclose(fwd[:, 2], 0.0, atol=1e-9)  # level
    if EXIFTOOL is not None:
        tool = exiftool_json(*sorted(src.glob("*.jpg")))
        np.testing.assert_allclose(session.gnss.lat_deg, [d["GPSLatitude"] for d in tool],
                                   atol=1e-7)
        np.testing.assert_allclose(session.gnss.lon_deg, [d["GPSLongitude"] for d in tool],
                                   atol=1e-7)
        np.testing.assert_allclose(session.gnss.height_m, [d["GPSAltitude"] for d in tool])
        times = [json.loads(str(d["ImageDescription"]))["MAPCaptureTime"] for d in tool]
        assert session.gnss.t_ns.tolist() == [
            ns(datetime.strptime(t, "%Y_%m_%d_%H_%M_%S_%f").replace(tzinfo=UTC).isoformat())
            for t in times]


def test_hand_made_exif_known_answers(drive: Path, tmp_path: Path) -> None:
    report = import_recording([drive], tmp_path / "b")
    session = read_session(tmp_path / "b")
    assert session.gnss is not None and session.frames is not None
    # sorted by capture time, not by name (IMG_0003 was taken first)
    assert session.frames.t_ns.tolist() == [ns(f"2026-05-28T14:26:4{i}.250-06:00")
                                            for i in range(4)]
    np.testing.assert_allclose(session.gnss.lat_deg, 51.0466 + np.arange(4) * 1e-4, atol=1e-7)
    np.testing.assert_allclose(session.gnss.lon_deg, -114.0719 + np.arange(4) * 1e-4,
                               atol=1e-7)
    np.testing.assert_allclose(session.gnss.h_acc_m, 3.5)  # GPSHPositioningError
    np.testing.assert_allclose(session.gnss.height_m, 1048.5)
    assert "import.attitude_from_track" in {p.code for p in report.problems}
    fp = frame_poses(session, ("exif",), 2.0)
    fwd = fp.ned_from_camera[:, :, 2]
    heading = np.degrees(np.arctan2(fwd[:, 1], fwd[:, 0]))
    # the geodesic azimuth from the first photo to the third (central difference at the second)
    az, _, _ = Geod(ellps="WGS84").inv(-114.0719, 51.0466, -114.0719 + 2e-4, 51.0466 + 2e-4)
    assert heading[1] == pytest.approx(az, abs=0.01)


@needs_exiftool
def test_hand_made_exif_matches_exiftool_and_mapillary_tools(tmp_path: Path) -> None:
    p = make_photo(tmp_path / "a.jpg", -33.8567844, 151.2152967, "2026:01:02 03:04:05",
                   subsec="678", offset="+11:00", direction=(271.25, "T"))
    meta = read_photo(p)
    tool = exiftool_json(p)[0]
    assert meta.lat_deg == pytest.approx(float(str(tool["GPSLatitude"])), abs=1e-7)
    assert meta.lon_deg == pytest.approx(float(str(tool["GPSLongitude"])), abs=1e-7)
    assert meta.heading_deg == pytest.approx(float(str(tool["GPSImgDirection"])))
    assert meta.t_ns == ns("2026-01-02T03:04:05.678+11:00")
    text = str(tool["SubSecDateTimeOriginal"])  # "2026:01:02 03:04:05.678+11:00"
    assert meta.t_ns == ns(text.replace(":", "-", 2).replace(" ", "T"))
    exif_read = pytest.importorskip("mapillary_tools.exif_read")
    mt = exif_read.ExifRead(p)
    lon, lat = mt.extract_lon_lat()
    assert (lat, lon) == (pytest.approx(meta.lat_deg, abs=1e-7),
                          pytest.approx(meta.lon_deg, abs=1e-7))
    captured = mt.extract_capture_time()
    assert abs(int(captured.timestamp() * 1e9) - meta.t_ns) < 1_000_000  # 1 ms


def test_utc_offset_from_gps_time(tmp_path: Path) -> None:
    p = make_photo(tmp_path / "a.jpg", 48.1, 11.5, "2026:07:01 14:00:00", subsec="5",
                   gps_time=datetime(2026, 7, 1, 11, 59, 58, tzinfo=UTC))
    meta = read_photo(p)
    assert meta.utc_offset_s == 7200  # 2 h 0 min 2 s rounds to +02:00
    assert meta.t_ns == ns("2026-07-01T12:00:00.500+00:00")


def test_magnetic_direction_is_kept_magnetic(tmp_path: Path) -> None:
    folder = tmp_path / "p"
    folder.mkdir()
    for i in range(2):
        make_photo(folder / f"{i}.jpg", 51.0 + i * 1e-4, -114.0, f"2026:05:28 14:26:4{i}",
                   offset="-06:00", direction=(10.0, "M"))
    import_recording([folder], tmp_path / "b")
    manifest = json.loads((tmp_path / "b" / "manifest.json").read_text())
    assert manifest["sensors"]["orientation"]["heading_reference"] == "magnetic"


def test_photos_without_gps_refused_nothing_written(drive: Path, tmp_path: Path) -> None:
    ok, buf = cv2.imencode(".jpg", np.zeros((48, 64, 3), np.uint8))
    assert ok
    (drive / "plain.jpg").write_bytes(buf.tobytes())
    with pytest.raises(BundleError) as exc:
        import_recording([drive], tmp_path / "b")
    assert exc.value.code == "import.photo_no_gps" and "plain.jpg" in str(exc.value)
    assert not (tmp_path / "b").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["photos"]  # no partial folder either


def test_refusals(tmp_path: Path) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "notes.txt").write_text("x")
    with pytest.raises(BundleError) as exc:
        import_recording([empty], tmp_path / "o")
    assert exc.value.code == "import.unknown_source"
    one = tmp_path / "one"
    one.mkdir()
    make_photo(one / "a.jpg", 51.0, -114.0, "2026:05:28 14:26:40", offset="-06:00")
    with pytest.raises(BundleError) as exc:
        import_recording([one], tmp_path / "o")
    assert exc.value.code == "import.too_few_photos"
    with pytest.raises(BundleError) as exc:
        import_recording([tmp_path / "nope"], tmp_path / "o")
    assert exc.value.code == "bundle.not_found"
    assert not (tmp_path / "o").exists()


def test_out_exists_refused(drive: Path, tmp_path: Path) -> None:
    (tmp_path / "b").mkdir()
    with pytest.raises(BundleError) as exc:
        import_recording([drive], tmp_path / "b")
    assert exc.value.code == "import.out_exists"


def test_validate_reports_import_warnings(drive: Path, tmp_path: Path) -> None:
    import_recording([drive], tmp_path / "b")
    report, _ = validate(tmp_path / "b")
    assert report.ok
    warned = {p.code for p in report.problems if p.severity == "warning"}
    assert {"import.attitude_from_track", "import.intrinsics_from_exif",
            "import.height_above_msl", "import.order_from_time"} <= warned


def test_cli_import_json(drive: Path, tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "hdmap", "import", str(drive), "--out",
                        str(tmp_path / "b"), "--json"], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["ok"] and out["source"] == "photos" and out["summary"]["frames"] == 4
    r = subprocess.run([sys.executable, "-m", "hdmap", "import", str(drive), "--out",
                        str(tmp_path / "b"), "--json"], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 1 and json.loads(r.stdout)["problems"][0]["code"] == \
        "import.out_exists"


def test_invalid_bundle_is_not_left_behind(tmp_path: Path) -> None:
    """Two photos at one instant: the written bundle fails validation (gnss.duplicate_time)
    and the hidden partial folder is removed."""
    folder = tmp_path / "p"
    folder.mkdir()
    for i in range(2):
        make_photo(folder / f"{i}.jpg", 51.0 + i * 1e-4, -114.0, "2026:05:28 14:26:40",
                   offset="-06:00")
    with pytest.raises(BundleError) as exc:
        import_recording([folder], tmp_path / "b")
    assert "gnss.duplicate_time" in {p.code for p in exc.value.problems}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p"]
