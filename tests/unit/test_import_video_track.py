"""``hdmap import clip.mp4 --track clip.gpx|clip.nmea``: a video with a separate track.

Hand-made videos (OpenCV) with a set ``mvhd`` creation time and tracks written from a known
drive (north at 10 m/s from 48.1 N 11.5 E); GPX checked against gpxpy and NMEA against
pynmea2 (the independent parsers ``scripts/test-tools.sh`` installs); the time alignment
(creation time as UTC, as local time, an explicit offset, none), and the refusals."""

from __future__ import annotations

import json
import re
import struct
import subprocess
import sys
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np
import pytest

from hdmap.bundle.images import video_frames
from hdmap.bundle.importers import ImportOptions, as_bundles, detect, import_recording
from hdmap.bundle.importers.gpx import parse_time_ns, read_gpx
from hdmap.bundle.importers.mp4 import Box, _creation
from hdmap.bundle.importers.nmea import checksum, parse_lines
from hdmap.bundle.importers.nmea import fixes as nmea_fixes
from hdmap.bundle.validate import read_session, validate
from hdmap.errors import BundleError
from tests.mp4_build import (
    box,
    drive_north,
    full,
    gga,
    gpx,
    rmc,
    with_creation,
    write_video,
)

gpxpy = pytest.importorskip("gpxpy", reason="bash scripts/test-tools.sh")
pynmea2 = pytest.importorskip("pynmea2", reason="bash scripts/test-tools.sh")

T0 = datetime(2026, 5, 28, 9, 30, 0, tzinfo=UTC)
FPS = 30.0
SECONDS = 3


def video(tmp: Path, creation: datetime | None, name: str = "clip.mp4") -> Path:
    plain = write_video(tmp / f"plain-{name}", int(FPS * SECONDS), FPS)
    if creation is None:
        return plain.rename(tmp / name)
    return with_creation(plain, tmp / name, int(creation.timestamp()))


def opts(track: Path | None = None, offset: float | None = None) -> ImportOptions:
    return ImportOptions(fov_deg=90.0, track=track, clock_offset_s=offset)


def refused(sources: list[Path], out: Path, o: ImportOptions) -> BundleError:
    with pytest.raises(BundleError) as exc:
        import_recording(sources, out, o)
    assert not out.exists()
    assert not [p for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.partial")]
    return exc.value


def warning(report_problems: list, code: str) -> str:  # type: ignore[type-arg]
    return next(p.message for p in report_problems if p.code == code)


def frame_times_s(out: Path) -> np.ndarray:
    s = read_session(out)
    assert s.frames is not None
    return np.asarray(s.frames.t_ns, dtype=np.int64)


def test_known_answers() -> None:
    # the doctest sentence of mapillary_tools' BlackVue parser (its checksum 0x61)
    body = "GPGGA,202530.00,5109.0262,N,11401.8407,W,5,40,0.5,1097.36,M,-17.00,M,18,TSTR"
    assert checksum(body) == 0x61
    log = parse_lines([f"${body}*61", f"${body}*62", f"${body}"])
    assert log.bad_checksum == 2 and len(log.sentences) == 1
    s = log.sentences[0]
    assert s.kind == "GGA" and s.tod_ms == (20 * 3600 + 25 * 60 + 30) * 1000
    assert s.lat_deg == pytest.approx(51 + 9.0262 / 60, abs=1e-12)
    assert s.lon_deg == pytest.approx(-(114 + 1.8407 / 60), abs=1e-12)
    assert s.alt_msl_m == 1097.36 and s.geoid_sep_m == -17.0 and s.hdop == 0.5
    base = int(datetime(2026, 5, 28, 9, 30, tzinfo=UTC).timestamp()) * 10**9
    assert parse_time_ns("2026-05-28T09:30:00Z") == base
    assert parse_time_ns("2026-05-28T11:30:00.25+02:00") == base + 250_000_000
    assert parse_time_ns("2026-05-28T09:30:00.123456789") == base + 123_456_789  # no zone: UTC
    with pytest.raises(ValueError, match="ISO 8601"):
        parse_time_ns("28.05.2026 09:30")


def test_gpx_1_0_speed_fix_and_untimed_points(tmp_path: Path) -> None:
    doc = tmp_path / "t.gpx"
    doc.write_text(
        '<gpx version="1.0" xmlns="http://www.topografix.com/GPX/1/0"><trk><trkseg>'
        '<trkpt lat="-33.5" lon="-70.25"><ele>600</ele><time>2026-05-28T09:30:00Z</time>'
        "<speed>12.5</speed></trkpt>"
        '<trkpt lat="-33.5001" lon="-70.25"><time>2026-05-28T09:30:01Z</time><fix>none</fix>'
        "</trkpt>"
        '<trkpt lat="-33.5002" lon="-70.25"><ele>601</ele></trkpt>'
        '<trkpt lat="-33.5003" lon="-70.25"><time>2026-05-28T09:30:03.5Z</time><extensions>'
        '<gpxtpx:TrackPointExtension xmlns:gpxtpx="http://www.garmin.com/xmlschemas/'
        'TrackPointExtension/v2"><gpxtpx:speed>11</gpxtpx:speed></gpxtpx:TrackPointExtension>'
        "</extensions></trkpt></trkseg></trk></gpx>")
    pts = read_gpx(doc)
    assert (pts.without_time, pts.no_fix, len(pts)) == (1, 1, 2)
    np.testing.assert_array_equal(pts.lat_deg, [-33.5, -33.5003])
    np.testing.assert_array_equal(pts.speed_mps, [12.5, 11.0])
    assert np.isnan(pts.ele_m[1]) and pts.ele_m[0] == 600.0
    theirs = [p for t in gpxpy.parse(doc.read_text()).tracks for seg in t.segments
              for p in seg.points if p.time is not None and p.type_of_gpx_fix != "none"]
    assert [p.time.timestamp() for p in theirs] == list(pts.utc_ns / 1e9)
    assert theirs[0].speed == 12.5


def test_nmea_date_rolls_over_midnight() -> None:
    day = datetime(2026, 5, 28, 23, 59, 59, tzinfo=UTC)
    nxt = day + timedelta(seconds=1)
    lines = [rmc(day, 48.1, 11.5), gga(day, 48.1, 11.5), gga(nxt, 48.1001, 11.5)]
    fx = nmea_fixes(parse_lines(lines))
    assert list(fx.utc_ns // 10**9) == [int(day.timestamp()), int(nxt.timestamp())]
    # GGA before any RMC: dated by the first RMC (the nearest day)
    fx = nmea_fixes(parse_lines([gga(day, 48.1, 11.5), rmc(nxt, 48.1, 11.5)]))
    assert list(fx.utc_ns // 10**9) == [int(day.timestamp()), int(nxt.timestamp())]


def test_gpx_matches_gpxpy_and_known_track(tmp_path: Path) -> None:
    mp4 = video(tmp_path, T0)
    points = drive_north(T0, 6, hz=1.0, start_s=-1.0)
    track = tmp_path / "clip.gpx"
    track.write_text(gpx(points, zone="+02:00"))
    assert detect([mp4], opts()) == "video_track"  # clip.gpx beside clip.mp4
    report = import_recording([mp4], tmp_path / "out", opts())
    assert report.ok, report.problems
    s = read_session(tmp_path / "out")
    assert s.gnss is not None and s.frames is not None
    theirs = [p for t in gpxpy.parse(track.read_text()).tracks for seg in t.segments
              for p in seg.points]
    assert len(s.gnss) == len(theirs) == 7
    np.testing.assert_allclose(s.gnss.lat_deg, [p.latitude for p in theirs], atol=1e-7, rtol=0)
    np.testing.assert_allclose(s.gnss.lon_deg, [p.longitude for p in theirs], atol=1e-7,
                               rtol=0)
    np.testing.assert_allclose(s.gnss.height_m, [p.elevation for p in theirs], atol=1e-3)
    np.testing.assert_allclose(s.gnss.t_ns / 1e9, [p.time.timestamp() for p in theirs],
                               atol=1e-3, rtol=0)
    np.testing.assert_allclose(s.gnss.lat_deg, [lat for _, lat, _ in points], atol=1e-7, rtol=0)
    np.testing.assert_allclose(s.gnss.h_acc_m, 0.8 * 5.0)  # hdop x 5 m
    # the creation time is UTC here: frame k at T0 + k / 30 s
    t = frame_times_s(tmp_path / "out")
    assert len(t) == FPS * SECONDS
    np.testing.assert_array_equal(t - int(T0.timestamp()) * 10**9,
                                  np.arange(len(t)) * 10**9 // int(FPS))  # ticks -> ns, truncated
    assert "read as UTC" in warning(report.problems, "import.clock_offset_assumed")
    assert {"import.height_above_msl", "import.accuracy_from_dop",
            "import.attitude_from_track", "import.intrinsics_from_fov"} <= {
                p.code for p in report.problems}
    assert [p.code for p in report.problems].count("import.height_above_msl") == 1
    assert "GPX <ele>" in warning(report.problems, "import.height_above_msl")
    manifest = json.loads((tmp_path / "out" / "manifest.json").read_text())
    assert manifest["import"]["source"] == "video_track"
    assert manifest["import"]["files"] == ["clip.mp4", "clip.gpx"]


def test_creation_time_in_local_time_is_found(tmp_path: Path) -> None:
    """A camera whose clock is on UTC+2 writes 11:30 for a 09:30 UTC start: only the -2 h
    shift makes the track (09:29..09:34 UTC) cover the video."""
    mp4 = video(tmp_path, T0 + timedelta(hours=2))
    track = tmp_path / "other-name.gpx"
    track.write_text(gpx(drive_north(T0, 6, start_s=-1.0)))
    report = import_recording([mp4], tmp_path / "out", opts(track))
    t = frame_times_s(tmp_path / "out")
    assert t[0] == int(T0.timestamp()) * 10**9
    msg = warning(report.problems, "import.clock_offset_assumed")
    assert "UTC+2 h" in msg and "-7200 s" in msg


def test_explicit_offset_and_a_wrong_one(tmp_path: Path) -> None:
    mp4 = video(tmp_path, T0 + timedelta(hours=1))
    track = tmp_path / "t.gpx"
    track.write_text(gpx(drive_north(T0, 4, hz=10.0, start_s=-0.5)))
    report = import_recording([mp4], tmp_path / "out", opts(track, offset=-3600.5))
    t = frame_times_s(tmp_path / "out")
    assert t[0] == int(T0.timestamp()) * 10**9 - 500_000_000
    assert "--clock-offset-s" in warning(report.problems, "import.clock_offset_assumed")
    err = refused([mp4], tmp_path / "o2", opts(track, offset=120.0))
    assert err.code == "import.track_outside_video"
    assert "--clock-offset-s -3600 " in str(err)  # what lines up the starts
    err = refused([mp4], tmp_path / "o3", opts(track, offset=float("nan")))
    assert err.code == "import.clock_offset_invalid"


def test_track_of_another_day_refused(tmp_path: Path) -> None:
    mp4 = video(tmp_path, T0)
    track = tmp_path / "t.gpx"
    track.write_text(gpx(drive_north(T0 + timedelta(days=2), 60)))
    err = refused([mp4], tmp_path / "out", opts(track))
    assert err.code == "import.track_outside_video"
    assert "2026-05-30 09:30:00.000" in str(err) and "nor shifted by any time zone" in str(err)


def test_no_creation_time_starts_at_the_track(tmp_path: Path) -> None:
    mp4 = video(tmp_path, None)
    track = tmp_path / "t.gpx"
    track.write_text(gpx(drive_north(T0, 5)))
    report = import_recording([mp4], tmp_path / "out", opts(track))
    assert frame_times_s(tmp_path / "out")[0] == int(T0.timestamp()) * 10**9
    assert "no creation time" in warning(report.problems, "import.clock_offset_assumed")


def test_frames_outside_the_track_are_left_out(tmp_path: Path) -> None:
    mp4 = video(tmp_path, T0)
    track = tmp_path / "t.gpx"
    track.write_text(gpx(drive_north(T0, 4, hz=10.0, start_s=1.0)))  # from 1 s into the video
    report = import_recording([mp4], tmp_path / "out", opts(track))
    assert report.ok
    s = read_session(tmp_path / "out")
    assert s.frames is not None and s.frames.frame_index is not None
    assert int(s.frames.frame_index[0]) == 30 and len(s.frames) == 60
    assert s.frames.t_ns[0] == int(T0.timestamp()) * 10**9 + 10**9
    assert "30 of 90 frames" in warning(report.problems, "import.frames_outside_track")
    # the frames the bundle lists decode to the video's frames 30.. (write_video: grey i * 7)
    grey = [float(np.median(im)) for im in video_frames(s.frames, [0, 1, 59])]
    np.testing.assert_allclose(grey, [(30 * 7) % 256, (31 * 7) % 256, (89 * 7) % 256],
                               atol=3.4)  # MPEG-4 rounding; neighbours are 7 apart


def nmea_log(points: list[tuple[datetime, float, float]], broken: int = 0,
             gga_only: bool = False) -> str:
    lines = ["$GPGSV,3,1,11,10,63,137,17,07,61,098,15,05,59,290,20,08,54,157,30*70"]
    for t, lat, lon in points:
        if not gga_only:
            lines.append(rmc(t, lat, lon))
        lines.append(gga(t, lat, lon))
    for k in range(broken):  # a flipped character: the checksum no longer matches
        i = 1 + 2 * k
        lines[i] = lines[i].replace(",N,", ",S,", 1)
    return "\r\n".join(lines) + "\r\n"


def test_nmea_matches_pynmea2_with_bad_lines_counted(tmp_path: Path) -> None:
    mp4 = video(tmp_path, T0)
    track = tmp_path / "clip.nmea"
    track.write_text(nmea_log(drive_north(T0, 4, hz=2.0, start_s=-0.5), broken=2))
    report = import_recording([mp4], tmp_path / "out", opts())
    assert report.ok, report.problems
    s = read_session(tmp_path / "out")
    assert s.gnss is not None
    theirs: dict[str, list] = {"RMC": [], "GGA": []}  # type: ignore[type-arg]
    for line in track.read_text().splitlines():
        try:
            msg = pynmea2.parse(line, check=True)
        except pynmea2.ParseError:
            continue  # pynmea2 refuses the same two lines
        if msg.sentence_type in theirs:
            theirs[msg.sentence_type].append(msg)
    # the two broken RMC lines are skipped; their epochs keep the GGA
    assert len(theirs["RMC"]) == 7 and len(theirs["GGA"]) == 9 == len(s.gnss)
    np.testing.assert_allclose(s.gnss.lat_deg, [m.latitude for m in theirs["GGA"]], atol=1e-9)
    np.testing.assert_allclose(s.gnss.lon_deg, [m.longitude for m in theirs["GGA"]], atol=1e-9)
    np.testing.assert_allclose(s.gnss.height_m, [float(m.altitude) + float(m.geo_sep)
                                                 for m in theirs["GGA"]], atol=1e-3)
    stamps = [datetime.combine(theirs["RMC"][0].datestamp, m.timestamp).replace(
        tzinfo=UTC).timestamp() for m in theirs["GGA"]]
    np.testing.assert_allclose(s.gnss.t_ns / 1e9, stamps, atol=1e-3, rtol=0)
    rmc_speed = {m.timestamp: m.spd_over_grnd * 1852 / 3600 for m in theirs["RMC"]}
    assert np.nanmax(np.abs(s.gnss.speed_mps - 10.0)) < 1e-3
    assert np.isnan(s.gnss.speed_mps).sum() == 2 and len(rmc_speed) == 7
    assert "2 lines with a missing or wrong checksum" in warning(
        report.problems, "import.nmea_lines_skipped")
    assert "import.height_above_msl" not in {p.code for p in report.problems}  # GGA geoid


def test_nmea_gga_only_dated_by_the_creation_time(tmp_path: Path) -> None:
    mp4 = video(tmp_path, T0)
    track = tmp_path / "t.txt"  # a logger's header first: told NMEA by its sentences
    track.write_text("# GPS logger v1.2\r\n" + nmea_log(drive_north(T0, 4), gga_only=True))
    import_recording([mp4], tmp_path / "out", opts(track))
    s = read_session(tmp_path / "out")
    assert s.gnss is not None
    assert s.gnss.t_ns[0] == int(T0.timestamp()) * 10**9
    no_time = video(tmp_path, None, "bare.mp4")
    err = refused([no_time], tmp_path / "o2", opts(track))
    assert err.code == "import.track_no_time" and "RMC" in str(err)


def test_track_refusals(tmp_path: Path) -> None:
    mp4 = video(tmp_path, T0)
    no_fix = tmp_path / "nofix.nmea"
    no_fix.write_text("\r\n".join(rmc(t, la, lo, status="V") for t, la, lo in
                                  drive_north(T0, 3)))
    err = refused([mp4], tmp_path / "o1", opts(no_fix))
    assert err.code == "import.no_gps_fix" and "0 fixes" in str(err)
    garbled = tmp_path / "garbled.nmea"
    garbled.write_text("\r\n".join(line[:-2] + "00" for line in
                                   nmea_log(drive_north(T0, 3)).splitlines()[1:]))
    err = refused([mp4], tmp_path / "o2", opts(garbled))
    assert err.code == "import.no_gps_fix" and "8 lines with a missing or wrong checksum" in str(
        err)
    not_gpx = tmp_path / "x.gpx"
    not_gpx.write_text("<kml><Document/></kml>")
    assert refused([mp4], tmp_path / "o3", opts(not_gpx)).code == "import.track_unreadable"
    bomb = tmp_path / "bomb.gpx"
    bomb.write_text('<?xml version="1.0"?><!DOCTYPE gpx [<!ENTITY a "aaaa">]><gpx>&a;</gpx>')
    assert refused([mp4], tmp_path / "o4", opts(bomb)).code == "import.track_unreadable"
    untimed = tmp_path / "route.gpx"
    untimed.write_text(gpx(drive_north(T0, 3)).replace("<time>", "<desc>").replace(
        "</time>", "</desc>"))
    assert refused([mp4], tmp_path / "o5", opts(untimed)).code == "import.track_no_time"
    assert refused([mp4], tmp_path / "o6", opts(tmp_path / "missing.gpx")).code == \
        "import.track_unreadable"
    assert refused([mp4], tmp_path / "o7", ImportOptions(track=no_fix)).code in (
        "import.no_intrinsics",)
    with pytest.raises(BundleError) as exc:
        detect([mp4])  # no track beside it
    assert exc.value.code == "import.no_telemetry" and "--track" in str(exc.value)


def test_cli_import_then_validate(tmp_path: Path) -> None:
    mp4 = video(tmp_path, T0 + timedelta(hours=2))
    track = tmp_path / "drive.gpx"
    track.write_text(gpx(drive_north(T0, 5, start_s=-1.0)))
    out = tmp_path / "b"
    r = subprocess.run([sys.executable, "-m", "hdmap", "import", str(mp4), "--track",
                        str(track), "--clock-offset-s", "-7200", "--fov-deg", "90", "--out",
                        str(out), "--json"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["ok"] and doc["source"] == "video_track" and doc["summary"]["frames"] == 90
    r = subprocess.run([sys.executable, "-m", "hdmap", "validate", str(out), "--json"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    codes = {p["code"] for p in json.loads(r.stdout)["problems"]}
    assert "import.clock_offset_assumed" in codes
    report, _ = validate(out)
    assert report.ok
    r = subprocess.run([sys.executable, "-m", "hdmap", "import", str(mp4), "--track",
                        str(track), "--clock-offset-s", "3600", "--fov-deg", "90", "--out",
                        str(tmp_path / "b2"), "--json"], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 1
    assert json.loads(r.stdout)["problems"][0]["code"] == "import.track_outside_video"
    assert not (tmp_path / "b2").exists()


def test_process_and_upload_find_the_track_beside_the_video(tmp_path: Path) -> None:
    """``hdmap process`` / ``upload`` convert with :func:`as_bundles`: clip.gpx beside
    clip.mp4 is the track; without it the video is refused (no telemetry)."""
    mp4 = video(tmp_path, T0)
    (tmp_path / "clip.GPX").write_text(gpx(drive_north(T0, 5)))
    ((given, bundle),) = as_bundles([mp4], tmp_path / "work", ImportOptions(fov_deg=90.0))
    assert given == mp4 and (bundle / "manifest.json").is_file()
    s = read_session(bundle)
    assert s.gnss is not None and len(s.gnss) == 6
    (tmp_path / "clip.GPX").unlink()
    with pytest.raises(BundleError) as exc:
        as_bundles([mp4], tmp_path / "work2", ImportOptions(fov_deg=90.0))
    assert exc.value.code == "import.no_telemetry"


def speed_mps(tau_s: np.ndarray) -> np.ndarray:
    """A drive whose speed changes (no period within +-10 s): 1..11 m/s."""
    return 6.0 + 3.0 * np.sin(2 * np.pi * tau_s / 7.0) + 2.0 * np.sin(2 * np.pi * tau_s / 3.1)


def test_offset_refined_by_optical_flow(tmp_path: Path) -> None:
    """The video truly starts at T0 but its clock says T0 + 2 s: the image of a texture that
    slides by the speed (0.5 px per frame per m/s) correlates with the track's speed at -2 s."""
    import cv2

    fps, n = 10.0, 150
    tau = np.arange(n) / fps
    px = np.concatenate([[0.0], np.cumsum(0.5 * speed_mps(tau[1:]))])
    rng = np.random.default_rng(7)
    texture = cv2.GaussianBlur(rng.integers(0, 255, (120, int(px[-1]) + 400, 3), np.uint8),
                               (0, 0), 2.0)
    plain = tmp_path / "plain.mp4"
    w = cv2.VideoWriter(str(plain), cv2.VideoWriter.fourcc(*"mp4v"), fps, (160, 120))
    for x in px:
        w.write(np.ascontiguousarray(texture[:, round(x):round(x) + 160]))
    w.release()
    mp4 = with_creation(plain, tmp_path / "clip.mp4", int(T0.timestamp()) + 2)
    fine = np.arange(-12.0, 27.0, 0.01)
    dist = np.concatenate([[0.0], np.cumsum(speed_mps(fine[1:]) * 0.01)])
    points = [(T0 + timedelta(seconds=float(t)), 48.1 + d / 111_200, 11.5)
              for t, d in zip(fine[::20], dist[::20], strict=True)]  # 5 Hz
    (tmp_path / "clip.gpx").write_text(gpx(points))
    first = int(T0.timestamp()) * 10**9
    plain_report = import_recording([mp4], tmp_path / "o1", opts())
    assert frame_times_s(tmp_path / "o1")[0] == first + 2 * 10**9  # the creation time's word
    o = ImportOptions(fov_deg=90.0, refine_offset=True)
    report = import_recording([mp4], tmp_path / "o2", o)
    assert abs(int(frame_times_s(tmp_path / "o2")[0]) - first) <= 200_000_000  # one sample
    msg = warning(report.problems, "import.clock_offset_assumed")
    assert "refined by optical flow" in msg and "-2.0 s" in msg
    assert "refined" not in warning(plain_report.problems, "import.clock_offset_assumed")
    # a constant speed says nothing about the offset: the start stays, and that is said
    const = video(tmp_path, T0, "const.mp4")
    track = tmp_path / "const.gpx"
    track.write_text(gpx(drive_north(T0, 8, start_s=-2.0)))
    report = import_recording([const], tmp_path / "o3", ImportOptions(
        fov_deg=90.0, track=track, refine_offset=True))
    assert frame_times_s(tmp_path / "o3")[0] == first
    assert "not refined by optical flow" in warning(report.problems,
                                                     "import.clock_offset_assumed")


def test_track_given_overrides_the_cameras_own_gps(tmp_path: Path) -> None:
    from tests.mp4_build import add_track, camm_drive, camm_track

    spec, samples = camm_track(camm_drive(T0.timestamp(), 3))
    mp4 = add_track(write_video(tmp_path / "v.mp4", 90, FPS), tmp_path / "camm.mp4", spec,
                    samples, creation_unix_s=int(T0.timestamp()))
    (tmp_path / "camm.gpx").write_text(gpx(drive_north(T0, 5)))
    assert detect([mp4], opts()) == "camm"  # a track beside it does not replace CAMM's GPS
    track = tmp_path / "camm.gpx"
    assert detect([mp4], opts(track)) == "video_track"
    import_recording([mp4], tmp_path / "out", opts(track))
    s = read_session(tmp_path / "out")
    assert s.gnss is not None and set(s.gnss.provider) == {"GPX track"}


def test_gpx_times_outside_2000_2100_count_as_untimed(tmp_path: Path) -> None:
    """Review finding: ``<time>0001-01-01T00:00:00Z</time>`` (a logger's "no time") was an
    OverflowError; times outside 2000..2100 are points without a usable time."""
    points = drive_north(T0, 6, hz=10.0)
    doc = gpx(points)
    stamps = re.findall(r"<time>([^<]*)</time>", doc)
    for old, new in zip(stamps[1:4], ["0001-01-01T00:00:00Z", "9999-12-31T23:59:59Z",
                                     "1999-12-31T23:59:59Z"], strict=True):
        doc = doc.replace(f"<time>{old}</time>", f"<time>{new}</time>")
    track = tmp_path / "t.gpx"
    track.write_text(doc)
    pts = read_gpx(track)
    assert (len(pts), pts.without_time) == (58, 3)
    want_ns = [round(t.timestamp() * 1000) * 10**6 for t, _, _ in points[:1] + points[4:]]
    assert list(pts.utc_ns) == want_ns
    report = import_recording([video(tmp_path, T0)], tmp_path / "out", opts(track))
    assert report.ok
    assert "3 track points without a usable time (a readable xsd:dateTime between 2000 and " \
        "2100 UTC)" in warning(report.problems, "import.gpx_points_skipped")
    none_left = tmp_path / "zero.gpx"
    none_left.write_text(re.sub(r"<time>[^<]*</time>", "<time>0001-01-01T00:00:00Z</time>",
                                doc))
    err = refused([tmp_path / "clip.mp4"], tmp_path / "o2", opts(none_left))
    assert err.code == "import.track_no_time"
    assert "none of the GPX track's 61 points has a usable <time>" in str(err)
    assert "0001-01-01" in (err.problems[0].hint or "")


def test_gpx_points_that_are_no_coordinate_are_a_counted_warning(tmp_path: Path) -> None:
    """Issue #27: a ``<trkpt lat="nan">`` (a logger without a fix) was dropped without a word
    (it reached the track and only the importer's finite check left it out). Such points
    are skipped, counted, and said as ``import.gpx_points_skipped`` through the bundle's
    validation, as ``hdmap validate`` prints it."""
    points = drive_north(T0, 6, hz=10.0)
    doc = gpx(points)
    lats = re.findall(r'lat="([^"]*)"', doc)
    for k, bad in zip((1, 2, 3, 5), ('lat="nan"', 'lat="NaN"', 'lat="91.0"', 'lat="-inf"'),
                      strict=True):
        doc = doc.replace(f'lat="{lats[k]}"', bad, 1)
    lons = re.findall(r'lon="([^"]*)"', doc)
    doc = doc.replace(f'lon="{lons[8]}"', 'lon="nan"', 1)
    track = tmp_path / "t.gpx"
    track.write_text(doc)
    pts = read_gpx(track)
    assert (len(pts), pts.bad_position, pts.without_time, pts.no_fix) == (len(points) - 5, 5, 0, 0)
    assert np.isfinite(pts.lat_deg).all() and np.isfinite(pts.lon_deg).all()
    out = tmp_path / "out"
    report = import_recording([video(tmp_path, T0)], out, opts(track))
    assert report.ok
    said = "5 with a lat / lon that is no coordinate (NaN, infinite or out of range)"
    assert said in warning(report.problems, "import.gpx_points_skipped")
    again, _ = validate(out)  # what hdmap validate reports from the written bundle
    assert said in warning(again.problems, "import.gpx_points_skipped")
    cli = subprocess.run([sys.executable, "-m", "hdmap", "validate", str(out), "--json"],
                         capture_output=True, text=True, check=False)
    assert cli.returncode == 0, cli.stderr
    codes = {p["code"]: p for p in json.loads(cli.stdout)["problems"]}
    assert said in codes["import.gpx_points_skipped"]["message"]
    assert codes["import.gpx_points_skipped"]["severity"] == "warning"


def test_gpx_with_an_unknown_xml_encoding_refused(tmp_path: Path) -> None:
    """Fuzz finding: ``<?xml encoding="U0TF-8"?>`` was a bare LookupError."""
    track = tmp_path / "t.gpx"
    track.write_text(gpx(drive_north(T0, 4)).replace('encoding="UTF-8"', 'encoding="U0TF-8"'))
    err = refused([video(tmp_path, T0)], tmp_path / "out", opts(track))
    assert err.code == "import.track_unreadable" and "unknown encoding" in str(err)


@pytest.mark.parametrize("offset_s", [1e20, -1e20, -3_155_760_001.0, float("inf")])
def test_clock_offset_out_of_range_refused(tmp_path: Path, offset_s: float) -> None:
    """Review finding: ``--clock-offset-s 1e20`` was an OverflowError in ``utc_text``; the
    library refuses it too (the API, ``hdmap process`` and ``hdmap upload`` call it)."""
    track = tmp_path / "t.gpx"
    track.write_text(gpx(drive_north(T0, 4)))
    err = refused([video(tmp_path, T0)], tmp_path / "out", opts(track, offset=offset_s))
    assert err.code == "import.clock_offset_invalid"
    assert "between -3155760000 and 3155760000 (100 years)" in str(err)


def test_clock_offset_at_the_bound_is_taken(tmp_path: Path) -> None:
    track = tmp_path / "t.gpx"
    track.write_text(gpx(drive_north(T0, 4)))
    err = refused([video(tmp_path, T0)], tmp_path / "out", opts(track, offset=-3_155_760_000))
    assert err.code == "import.track_outside_video"  # read, just not lined up
    assert "1926-05-" in str(err)


def test_cli_clock_offset_out_of_range_is_a_usage_error(tmp_path: Path) -> None:
    track = tmp_path / "t.gpx"
    track.write_text(gpx(drive_north(T0, 4)))
    mp4 = video(tmp_path, T0)
    run = subprocess.run([sys.executable, "-m", "hdmap", "import", str(mp4), "--track",
                          str(track), "--fov-deg", "90", "--clock-offset-s", "1e20", "--out",
                          str(tmp_path / "out")], capture_output=True, text=True, check=False)
    assert run.returncode == 2 and "Traceback" not in run.stderr
    assert "--clock-offset-s" in run.stderr and "3155760000" in run.stderr
    assert not (tmp_path / "out").exists()


def test_mvhd_creation_time_past_2100_is_no_creation_time() -> None:
    """A version 1 ``mvhd`` (64-bit seconds since 1904) far past 2100 would overflow the
    nanosecond times; it counts as a clock that was not set."""
    for unix_s, want in [(int(T0.timestamp()), int(T0.timestamp())), (4_102_444_800, None),
                         (2**63, None)]:
        buf = box("moov", full("mvhd", 1, struct.pack(">QQ", unix_s + 2_082_844_800, 0)))
        assert _creation(buf, Box("moov", 8, len(buf)), Path("x.mp4")) == want
