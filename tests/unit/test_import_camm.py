"""``hdmap import`` of CAMM MP4s: packets built from Google's CAMM layout (little-endian,
uint16 reserved + uint16 type), checked against known answers and mapillary_tools' CAMM
parser; GPS-epoch and Unix ``time_gps_epoch``; type 5 positions timed by the MP4's creation
time; and the refusals."""

from __future__ import annotations

import struct
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hdmap.bundle.importers import ImportOptions, detect, import_recording
from hdmap.bundle.importers.camm import gps_to_unix_s, parse_packet
from hdmap.bundle.validate import read_session
from hdmap.errors import BundleError
from tests.mp4_build import add_track, camm_drive, camm_packet, camm_track, write_video

camm_parser = pytest.importorskip("mapillary_tools.camm.camm_parser",
                                  reason="pip install --no-deps mapillary-tools")
T0 = datetime(2026, 5, 28, 9, 30, 0, tzinfo=UTC)
FOV = ImportOptions(fov_deg=90.0)


def camm_mp4(tmp: Path, timed: list[tuple[int, bytes]], seconds: int = 3,
             creation: int | None = None, name: str = "VID_0001.mp4") -> Path:
    video = write_video(tmp / "plain.mp4", 30 * seconds, 30.0)
    spec, samples = camm_track(timed)
    return add_track(video, tmp / name, spec, samples, creation_unix_s=creation)


def mapillary_camm(path: Path, telemetry_only: bool = False) -> Any:
    with path.open("rb") as f:
        info = camm_parser.extract_camm_info(f, telemetry_only=telemetry_only)
    assert info is not None
    return info


def refused(sources: list[Path], out: Path, opts: ImportOptions = FOV) -> BundleError:
    with pytest.raises(BundleError) as exc:
        import_recording(sources, out, opts)
    assert not out.exists()
    assert not [p for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.partial")]
    return exc.value


def test_packet_layout_known_answers() -> None:
    raw = struct.pack("<HHdidd7f", 0, 6, 1_400_000_000.5, 3, 48.1, 11.5, 520.5, 3.5, 5.0,
                      1.0, 2.0, 0.0, 0.5)
    assert len(raw) == 4 + 56
    kind, v = parse_packet(raw) or (None, ())
    assert kind == 6 and v[:4] == (1_400_000_000.5, 3, 48.1, 11.5) and v[5] == 3.5
    assert parse_packet(camm_packet(3, 0.5, -9.75, 0.25)) == (3, (0.5, -9.75, 0.25))
    assert parse_packet(struct.pack("<HH", 0, 42) + b"\0" * 8) is None  # a type we do not read
    with pytest.raises(ValueError, match="needs 28 bytes"):
        parse_packet(camm_packet(5, 48.1, 11.5, 520.0)[:-4])


def test_gps_time_to_utc() -> None:
    unix = T0.timestamp()
    assert gps_to_unix_s(unix - 315_964_800 + 18) == unix  # 18 leap seconds since 2017
    t2010 = datetime(2010, 6, 1, tzinfo=UTC).timestamp()
    assert gps_to_unix_s(t2010 - 315_964_800 + 15) == t2010


@pytest.mark.parametrize("time_field", ["gps", "unix", "unix_ms"])
def test_camm_mp4_matches_mapillary_tools(tmp_path: Path, time_field: str) -> None:
    mp4 = camm_mp4(tmp_path, camm_drive(T0.timestamp(), 3, time_field))
    assert detect([mp4]) == "camm"
    report = import_recording([mp4], tmp_path / "out", FOV)
    assert report.ok, report.problems
    s = read_session(tmp_path / "out")
    assert s.gnss is not None and s.frames is not None and s.accel is not None
    info = mapillary_camm(mp4)
    theirs = [*info.gps, *info.mini_gps]  # mapillary_tools 0.14 files type 6 under mini_gps
    assert len(s.gnss) == len(theirs) == 30
    np.testing.assert_allclose(s.gnss.lat_deg, [p.lat for p in theirs], rtol=0, atol=1e-7)
    np.testing.assert_allclose(s.gnss.lon_deg, [p.lon for p in theirs], rtol=0, atol=1e-7)
    t0 = T0.timestamp()
    # media time as mapillary_tools reads it (the first fix at 6 ms), on UTC by the fixes
    np.testing.assert_allclose(s.gnss.t_ns / 1e9 - t0, [p.time - 0.006 for p in theirs],
                               atol=1e-3)
    np.testing.assert_allclose(s.gnss.h_acc_m, 3.5)
    np.testing.assert_allclose(s.gnss.speed_mps, 10.0, rtol=1e-6)
    np.testing.assert_allclose((s.frames.t_ns[:2] / 1e9 - t0), [-0.006, 1 / 30 - 0.006],
                               atol=1e-6)
    imu = mapillary_camm(mp4, telemetry_only=True)
    np.testing.assert_allclose(s.accel.xyz, [[a.x, a.y, a.z] for a in imu.accl], atol=1e-6)
    np.testing.assert_allclose(s.accel.t_ns / 1e9 - t0 + 0.006, [a.time for a in imu.accl],
                               atol=1e-3)
    codes = {p.code for p in report.problems}
    assert {"import.clock_offset_estimated", "import.imu_axes_assumed",
            "import.intrinsics_from_fov", "import.attitude_from_track"} <= codes
    detail = next(p.message for p in report.problems if p.code == "import.clock_offset_estimated"
                  and "time_gps_epoch" in p.message)
    assert {"gps": "GPS seconds", "unix": "Unix seconds", "unix_ms": "Unix milli"}[
        time_field] in detail


def test_time_reading_closest_to_creation(tmp_path: Path) -> None:
    # Unix seconds of 2016 read as GPS time would be 2026: the creation time (2016) decides
    t2016 = datetime(2016, 3, 1, tzinfo=UTC).timestamp()
    mp4 = camm_mp4(tmp_path, camm_drive(t2016, 3, "unix"), creation=int(t2016))
    import_recording([mp4], tmp_path / "out", FOV)
    s = read_session(tmp_path / "out")
    assert s.gnss is not None
    assert abs(s.gnss.t_ns[0] / 1e9 - t2016) < 1e-3


def test_min_gps_timed_by_creation_time(tmp_path: Path) -> None:
    creation = int(T0.timestamp())
    timed = [(k * 100, camm_packet(5, 48.1 + k * 1e-5, 11.5, 520.0)) for k in range(30)]
    mp4 = camm_mp4(tmp_path, timed, creation=creation)
    report = import_recording([mp4], tmp_path / "out", FOV)
    s = read_session(tmp_path / "out")
    assert s.gnss is not None
    info = mapillary_camm(mp4)
    np.testing.assert_allclose(s.gnss.lat_deg, [p.lat for p in info.mini_gps], atol=1e-7)
    np.testing.assert_allclose(s.gnss.t_ns / 1e9 - creation, [p.time for p in info.mini_gps],
                               atol=1e-3)
    assert any("creation time" in p.message for p in report.problems)
    err = refused([camm_mp4(tmp_path, timed, name="nocreation.mp4")], tmp_path / "out2")
    assert err.code == "import.no_gps_time"


def test_refusals(tmp_path: Path) -> None:
    imu_only = [(k * 10, camm_packet(3, 0.0, -9.81, 0.0)) for k in range(100)]
    assert refused([camm_mp4(tmp_path, imu_only, name="imu.mp4")],
                   tmp_path / "o1").code == "import.no_gps_fix"
    drive = camm_drive(T0.timestamp(), 3)
    no_fix = [(t, p[:12] + struct.pack("<i", 0) + p[16:]) if p[2] == 6 else (t, p)
              for t, p in drive]  # gps_fix_type 0
    assert refused([camm_mp4(tmp_path, no_fix, name="nofix.mp4")],
                   tmp_path / "o2").code == "import.no_gps_fix"
    mp4 = camm_mp4(tmp_path, drive, name="ok.mp4")
    err = refused([mp4], tmp_path / "o3", ImportOptions())
    assert err.code == "import.no_intrinsics" and "--fov-deg" in str(err)
    short = [(0, camm_packet(6, 1.0, 3, 48.1, 11.5, 0, 0, 0, 0, 0, 0, 0)[:30]), *drive[1:]]
    err = refused([camm_mp4(tmp_path, short, name="short.mp4")], tmp_path / "o4")
    assert err.code == "import.bad_telemetry" and "sample 0" in str(err)
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(mp4.read_bytes()[:-100])
    assert refused([cut], tmp_path / "o5").code == "import.mp4_truncated"
