"""``hdmap import`` of BlackVue dashcam MP4s: a real (OpenCV) video with BlackVue's top-level
``free`` box (``cprt`` + ``gps `` with ``[camera ms]$GPRMC...`` lines) inserted before
``mdat``, checked against mapillary_tools' BlackVue parser and the known drive; the camera
clock on local time; bad checksums; no fix."""

from __future__ import annotations

import json
import re
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np
import pytest

from hdmap.bundle.images import video_frames
from hdmap.bundle.importers import ImportOptions, detect, import_recording
from hdmap.bundle.importers.blackvue import model_from_cprt
from hdmap.bundle.importers.nmea import parse_lines
from hdmap.bundle.validate import read_session, validate
from hdmap.errors import BundleError
from tests.mp4_build import (
    blackvue_free,
    box,
    drive_north,
    gga,
    insert_top_box,
    rmc,
    write_video,
)

blackvue_parser = pytest.importorskip("mapillary_tools.blackvue_parser",
                                      reason="bash scripts/test-tools.sh")

T0 = datetime(2026, 5, 28, 9, 30, 0, tzinfo=UTC)
FOV = ImportOptions(fov_deg=120.0)
#: the camera's clock runs on UTC+2, and logs each epoch 120 ms after its fix
CLOCK_MS = 7_200_000 + 120


def gps_lines(points: list[tuple[datetime, float, float]], status: str = "A",
              gga_only: bool = False) -> list[str]:
    out = []
    for t, lat, lon in points:
        cam = int(t.timestamp() * 1000) + CLOCK_MS
        if not gga_only:
            out.append(f"[{cam}]{rmc(t, lat, lon, status=status, talker='GN')}")
        out.append(f"[{cam}]{gga(t, lat, lon, quality=0 if status == 'V' else 1, talker='GN')}")
        out.append(f"[{cam}]$GNVTG,,T,,M,19.438,N,36.000,K,A*3D")
    return out


def blackvue_mp4(tmp: Path, lines: list[str], name: str = "20260528_113000_NF.mp4") -> Path:
    plain = write_video(tmp / "plain.mp4", 90, 30.0)
    return insert_top_box(plain, tmp / name, blackvue_free(lines))


def refused(mp4: Path, out: Path, opts: ImportOptions = FOV) -> BundleError:
    with pytest.raises(BundleError) as exc:
        import_recording([mp4], out, opts)
    assert not out.exists()
    return exc.value


def test_blackvue_matches_mapillary_tools(tmp_path: Path) -> None:
    points = drive_north(T0, 3)
    mp4 = blackvue_mp4(tmp_path, gps_lines(points))
    assert detect([mp4]) == "blackvue"
    report = import_recording([mp4], tmp_path / "out", FOV)
    assert report.ok, report.problems
    s = read_session(tmp_path / "out")
    assert s.gnss is not None and s.frames is not None
    with mp4.open("rb") as f:
        info = blackvue_parser.extract_blackvue_info(f)
        f.seek(0)  # its model look-up reads on from where the GPS look-up stopped
        assert blackvue_parser.extract_camera_model(f) == "DR900X Plus"
    assert info is not None and info.gps
    assert len(s.gnss) == len(info.gps) == 4
    np.testing.assert_allclose(s.gnss.lat_deg, [p.lat for p in info.gps], atol=1e-7, rtol=0)
    np.testing.assert_allclose(s.gnss.lon_deg, [p.lon for p in info.gps], atol=1e-7, rtol=0)
    np.testing.assert_allclose(s.gnss.t_ns / 1e9, [p.epoch_time for p in info.gps], atol=1e-3,
                               rtol=0)
    # the known drive: the fix times (the camera's log lag removed by the RMC offset)
    np.testing.assert_allclose(s.gnss.t_ns / 1e9, [t.timestamp() for t, _, _ in points],
                               atol=1e-3, rtol=0)
    np.testing.assert_allclose(s.gnss.lat_deg, [lat for _, lat, _ in points], atol=1e-7, rtol=0)
    np.testing.assert_allclose(s.gnss.height_m, 520.0 + 47.5, atol=1e-6)  # GGA + geoid
    np.testing.assert_allclose(s.gnss.speed_mps, 10.0, atol=1e-3)
    # the video starts at the log's first line; frames 1/30 s apart from there
    first = int(T0.timestamp()) * 10**9
    assert s.frames.t_ns[0] == first and len(s.frames) == 90
    assert s.frames.t_ns[30] - first == 10**9
    grey = [float(np.median(im)) for im in video_frames(s.frames, [0, 30, 89])]
    np.testing.assert_allclose(grey, [0, (30 * 7) % 256, (89 * 7) % 256], atol=3.4)
    codes = {p.code for p in report.problems}
    assert {"import.clock_offset_estimated", "import.clock_offset_assumed",
            "import.accuracy_from_dop", "import.intrinsics_from_fov"} <= codes
    est = next(p.message for p in report.problems if p.code == "import.clock_offset_estimated"
               and "camera clock" in p.message)
    assert "-7200.120 s" in est
    report2, _ = validate(tmp_path / "out")
    assert report2.ok
    manifest = json.loads((tmp_path / "out" / "manifest.json").read_text())
    assert manifest["device"]["model"] == "BlackVue DR900X Plus"
    assert manifest["import"]["source"] == "blackvue"


def test_gga_only_log_dated_by_the_camera_clock(tmp_path: Path) -> None:
    points = drive_north(T0, 3)
    mp4 = blackvue_mp4(tmp_path, gps_lines(points, gga_only=True))
    import_recording([mp4], tmp_path / "out", FOV)
    s = read_session(tmp_path / "out")
    assert s.gnss is not None
    np.testing.assert_allclose(s.gnss.t_ns / 1e9, [t.timestamp() for t, _, _ in points],
                               atol=1e-3, rtol=0)


def test_bad_checksums_skipped_and_counted(tmp_path: Path) -> None:
    lines = gps_lines(drive_north(T0, 4))
    lines[3] = lines[3][:-2] + "00"  # the second epoch's RMC
    lines[4] = lines[4][:-3]  # its GGA without the checksum
    mp4 = blackvue_mp4(tmp_path, lines)
    report = import_recording([mp4], tmp_path / "out", FOV)
    s = read_session(tmp_path / "out")
    assert s.gnss is not None and len(s.gnss) == 4  # 5 epochs, one lost
    assert not np.isclose(s.gnss.t_ns / 1e9, (T0 + timedelta(seconds=1)).timestamp(),
                          atol=0.5, rtol=0).any()
    assert set(s.gnss.provider) == {"BlackVue RMC+GGA"}
    msg = next(p.message for p in report.problems if p.code == "import.nmea_lines_skipped")
    assert "2 lines with a missing or wrong checksum" in msg


def test_refusals(tmp_path: Path) -> None:
    no_fix = blackvue_mp4(tmp_path, gps_lines(drive_north(T0, 3), status="V"), "nofix.mp4")
    err = refused(no_fix, tmp_path / "o1")
    assert err.code == "import.no_gps_fix"
    ok = blackvue_mp4(tmp_path, gps_lines(drive_north(T0, 3)), "ok.mp4")
    err = refused(ok, tmp_path / "o2", ImportOptions())
    assert err.code == "import.no_intrinsics" and "--fov-deg" in str(err)
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(ok.read_bytes()[:-100])
    assert refused(cut, tmp_path / "o3").code == "import.mp4_truncated"
    plain = write_video(tmp_path / "plain2.mp4", 30, 30.0)
    with pytest.raises(BundleError) as exc:
        detect([plain])
    assert exc.value.code == "import.no_telemetry"


def test_camera_times_past_2100_make_the_line_unreadable(tmp_path: Path) -> None:
    """Found hunting overflows: a ``[camera ms]`` of 20 digits was an OverflowError (int64),
    one of 16 was kept (and wrapped around in ns); one at or past 2100 makes its line
    unreadable."""
    lines = gps_lines(drive_north(T0, 4))
    cam = lines[3][1:lines[3].index("]")]  # the second epoch's RMC and GGA
    lines[3] = lines[3].replace(cam, "9" * 20)
    lines[4] = lines[4].replace(cam, "9" * 16)
    log = parse_lines(lines)
    assert (log.unreadable, log.bad_checksum, log.first_bad_line) == (2, 0, 4)
    log = parse_lines([re.sub(r"^\[\d+\]", "[" + "9" * 5000 + "]", lines[0])])  # > 4300 digits
    assert (log.unreadable, log.sentences) == (1, [])
    mp4 = blackvue_mp4(tmp_path, lines)
    report = import_recording([mp4], tmp_path / "out", FOV)
    s = read_session(tmp_path / "out")
    assert s.gnss is not None and len(s.gnss) == 4
    msg = next(p.message for p in report.problems if p.code == "import.nmea_lines_skipped")
    assert "2 with unreadable fields (first at line 4)" in msg
    for digits, code in [(16, "import.no_gps_fix"), (20, "import.no_gps_time")]:
        every = [re.sub(r"^\[\d+\]", "[" + "9" * digits + "]", line) for line in lines]
        err = refused(blackvue_mp4(tmp_path, every, f"all{digits}.mp4"), tmp_path / "o2")
        assert err.code == code, str(err)
    assert "10 with unreadable fields (first at line 1)" in str(
        refused(blackvue_mp4(tmp_path, [re.sub(r"^\[\d+\]", "[" + "9" * 16 + "]", line)
                                        for line in lines], "all.mp4"), tmp_path / "o3"))


def test_model_box_nested_past_the_stack_is_no_model(tmp_path: Path) -> None:
    """Found hunting: a ``cprt`` of 100000 ``[`` was a bare RecursionError (json.loads); a
    ``"model": null`` read as "None"."""
    assert model_from_cprt(b"[" * 100_000) == ""
    assert model_from_cprt(b'{"model": null}') == ""
    assert model_from_cprt(b"Pittasoft Co., Ltd.;DR900S-1CH;1.0") == "DR900S-1CH"
    gps = "".join(line + "\r\n" for line in gps_lines(drive_north(T0, 3))).encode()
    plain = write_video(tmp_path / "plain.mp4", 90, 30.0)
    mp4 = insert_top_box(plain, tmp_path / "bv.mp4",
                         box("free", box("gps ", gps), box("cprt", b"[" * 100_000)))
    import_recording([mp4], tmp_path / "out", FOV)
    assert read_session(tmp_path / "out").manifest["device"]["model"] == "BlackVue"
