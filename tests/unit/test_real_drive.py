"""A real walk end to end (issue #27 item 3): OpenSfM's Lund photos (tests/data/real_drive,
README there) through ``hdmap import`` -> ``hdmap validate`` -> ``hdmap process --map`` with
the bundled models. No surveyed map of that street exists: the track is checked against
the photos' own EXIF positions (exiftool's values, read independently with ``exifread``),
and the headings against the direction of travel."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import exifread
import numpy as np
import pytest

from hdmap.bundle.importers import import_recording
from hdmap.bundle.importers.track import track_heading_deg
from hdmap.bundle.validate import read_session
from hdmap.pipeline.poses import frame_poses

LUND = Path(__file__).resolve().parents[1] / "data" / "real_drive" / "lund"
pytestmark = pytest.mark.skipif(not LUND.is_dir(), reason="tests/data/real_drive not present")


def exif_position(path: Path) -> tuple[float, float, float]:
    """Latitude, longitude (degrees) and the compass heading, read with exifread alone."""
    with path.open("rb") as f:
        tags = exifread.process_file(f, details=False)

    def deg(name: str) -> float:
        d, m, s = (float(v.num) / float(v.den) for v in tags[f"GPS {name}"].values)
        sign = -1 if str(tags[f"GPS {name}Ref"]).upper() in ("S", "W") else 1
        return sign * (d + m / 60 + s / 3600)

    desc = json.loads(str(tags["Image ImageDescription"]))
    return deg("GPSLatitude"), deg("GPSLongitude"), desc["MAPCompassHeading"]["TrueHeading"]


def heading_deg(ned_from_camera: np.ndarray) -> np.ndarray:
    fwd = ned_from_camera[:, :, 2]
    return np.mod(np.degrees(np.arctan2(fwd[:, 1], fwd[:, 0])), 360.0)


def off_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs((a - b + 180.0) % 360.0 - 180.0)


def test_lund_walk_track_and_headings(tmp_path: Path) -> None:
    photos = sorted(LUND.glob("*.jpg"))
    assert len(photos) == 29
    report = import_recording([LUND], tmp_path / "b")
    assert report.ok
    codes = {p.code: p.message for p in report.problems}
    # the app's compass points half a turn away from the walk on photos 01..20
    assert "20 of 29 photos" in codes["import.compass_against_track"]
    assert "import.accuracy_from_dop" not in codes  # MAPGPSAccuracyMeters: 10 m, then 5 m
    session = read_session(tmp_path / "b")
    assert session.gnss is not None and session.frames is not None
    theirs = np.array([exif_position(p) for p in photos])
    np.testing.assert_allclose(session.gnss.lat_deg, theirs[:, 0], atol=1e-9)
    np.testing.assert_allclose(session.gnss.lon_deg, theirs[:, 1], atol=1e-9)
    np.testing.assert_allclose(session.gnss.h_acc_m, [10.0] * 2 + [5.0] * 27)
    fp = frame_poses(session, ("exif",), 2.0)
    assert fp.usable.all()
    np.testing.assert_allclose(fp.position_llh[:, :2], theirs[:, :2], atol=1e-9)
    travel = track_heading_deg(theirs[:, 0], theirs[:, 1])
    # the walk goes north (noisy GNSS: 5 m accuracy at 5 to 10 m between photos)
    assert off_deg(travel, np.zeros(29)).max() < 60.0
    cam = heading_deg(fp.ned_from_camera)
    assert off_deg(cam, travel).max() < 35.0  # the compass kept on 21..29 is within 35 deg
    compass = theirs[:, 2]
    assert (off_deg(compass[:20], travel[:20]) > 90).all()  # why 01..20 take the track's
    np.testing.assert_allclose(cam[20:], compass[20:], atol=1e-6)
    np.testing.assert_allclose(cam[:20], travel[:20], atol=1e-6)


def test_lund_walk_import_validate_process(tmp_path: Path) -> None:
    """The commands a user runs, on seven photos (16..22: both compass kinds) to keep it
    short: import, validate, process into a SQLite map with the bundled ONNX models."""
    part = tmp_path / "photos"
    part.mkdir()
    for p in sorted(LUND.glob("*.jpg"))[15:22]:
        shutil.copy2(p, part / p.name)

    def hdmap(*args: str) -> dict:  # type: ignore[type-arg]
        out = subprocess.run([sys.executable, "-m", "hdmap", *args, "--json"],
                             capture_output=True, text=True, check=False, timeout=600)
        assert out.returncode == 0, out.stderr[-2000:]
        got: dict = json.loads(out.stdout)  # type: ignore[type-arg]
        return got

    imported = hdmap("import", str(part), "--out", str(tmp_path / "b"))
    assert imported["source"] == "photos" and imported["ok"]
    checked = hdmap("validate", str(tmp_path / "b"))
    assert checked["summary"]["frames"] == 7 and checked["summary"]["median_h_acc_m"] == 5.0
    done = hdmap("process", str(tmp_path / "b"), "--map", str(tmp_path / "map.sqlite"))
    s = done["sessions"][0]
    assert s["applied"] is True
    assert s["counts"]["frames"] == 7 and s["counts"]["inaccurate_frames"] == 0
    assert s["counts"]["keyframes"] >= 6
    assert s["counts"]["detections"] >= 1  # parked cars (dynamic_obstacle) on that street
    assert "import.compass_against_track" in {w["code"] for w in s["warnings"]}


def test_track_heading_at_walking_speed_with_a_fast_gnss() -> None:
    """Found on gpmf-parser's real ``max-heromode.mp4`` (a GoPro MAX carried at 1.2 m/s, GPS5
    at 18 Hz): neighbouring fixes 7 cm apart gave no heading at all (``import.no_motion``,
    though the camera walked 11 m). The neighbours are now taken far enough out."""
    from pyproj import Geod

    n, step_m = 200, 1.2 / 18.0
    lon, lat, _ = Geod(ellps="WGS84").fwd(np.full(n, -117.3273), np.full(n, 33.1267),
                                          np.full(n, 150.0), np.arange(n) * step_m)
    got = track_heading_deg(np.asarray(lat), np.asarray(lon))
    assert np.isfinite(got).all()
    assert off_deg(got, np.full(n, 150.0)).max() < 1e-3  # a geodesic turns slightly
    # a standing camera (2 cm jitter) still has no direction of travel
    rng = np.random.default_rng(0)
    still = track_heading_deg(33.1267 + rng.normal(0, 1e-7, 50), -117.3 + rng.normal(0, 1e-7, 50))
    assert np.isnan(still).all()
    # fixes far apart keep the old rule exactly: previous to next
    lon2, lat2, _ = Geod(ellps="WGS84").fwd(np.full(5, 13.0), np.full(5, 55.0), np.full(5, 10.0),
                                            np.arange(5) * 8.0)
    np.testing.assert_allclose(track_heading_deg(np.asarray(lat2), np.asarray(lon2)), 10.0,
                               atol=1e-3)


GOPRO = LUND.parent / "gopro" / "max-heromode.mp4"


@pytest.mark.skipif(not GOPRO.is_file(), reason="bash scripts/fetch_real_samples.sh")
def test_real_gopro_max_walk_matches_exiftool(tmp_path: Path) -> None:
    """gpmf-parser's real MAX clip: every GPS5 sample as exiftool reads it (1e-7 deg), and
    a heading for every frame along the walk (it was ``import.no_motion`` before)."""
    report = import_recording([GOPRO], tmp_path / "b")
    assert report.ok
    session = read_session(tmp_path / "b")
    g = session.gnss
    assert g is not None and len(g) == 191
    tool = shutil.which("exiftool")
    if tool is not None:
        out = subprocess.run([tool, "-ee", "-n", "-G3", "-GPSLatitude", "-GPSLongitude",
                              str(GOPRO)], capture_output=True, text=True, check=True).stdout
        rows = [line for line in out.splitlines() if line.startswith("[Doc")]
        lat = [float(r.split(":")[1]) for r in rows if "Latitude" in r]
        lon = [float(r.split(":")[1]) for r in rows if "Longitude" in r]
        np.testing.assert_allclose(g.lat_deg, lat, atol=1e-7)
        np.testing.assert_allclose(g.lon_deg, lon, atol=1e-7)
    fp = frame_poses(session, ("GoPro GPS5",), 2.0)
    assert fp.usable.mean() > 0.9
    travel = track_heading_deg(g.lat_deg, g.lon_deg)
    assert np.isfinite(travel).all()
    # the walk heads south-south-east (11 m in 10 s): the frames look that way
    cam = heading_deg(fp.ned_from_camera[fp.usable])
    assert off_deg(cam, np.full(len(cam), 150.0)).max() < 40.0
