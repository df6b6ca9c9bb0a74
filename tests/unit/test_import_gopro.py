"""``hdmap import`` of GoPro MP4s (GPMF): hand-made payloads built from the GPMF KLV layout
checked against known answers and mapillary_tools' GPMF parser, real HERO5 / HERO6 / Fusion
payloads (gpmf-parser's samples, tests/data/gpmf) against mapillary_tools, and the refusals
(truncated, no fix, no telemetry, not an MP4) leaving nothing behind."""

from __future__ import annotations

import struct
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hdmap.bundle.importers import ImportOptions, detect, import_recording
from hdmap.bundle.importers.gopro_telemetry import gpsu_ns, read_gopro, to_camera
from hdmap.bundle.importers.gpmf import numbers, parse_klv, streams, type_dtype
from hdmap.bundle.importers.mp4 import open_movie, sample_offsets
from hdmap.bundle.validate import read_session
from hdmap.errors import BundleError
from tests.mp4_build import (
    TrackSpec,
    add_track,
    box,
    chars,
    gopro_second,
    ints,
    klv,
    nest,
    sample_entry,
    sparse_movie,
    visual_entry,
    write_video,
)

DATA = Path(__file__).resolve().parent.parent / "data" / "gpmf"
mapillary = pytest.importorskip("mapillary_tools.gpmf.gpmf_parser",
                                reason="pip install --no-deps mapillary-tools")
T0 = datetime(2026, 5, 28, 9, 30, 0, tzinfo=UTC)


def gps9_payload(second: int, fixes: int = 10) -> bytes:
    """One second of GPS9 (each fix with its own time, DOP and fix), driving east."""
    days = (T0.date() - datetime(2000, 1, 1).date()).days
    midnight = T0.hour * 3600 + T0.minute * 60 + second
    rows = b"".join(struct.pack(">lllllllHH", 481_000_000, round((11.5 + (second * fixes + i)
                                * 1e-5) * 1e7), 520_123, 10_000, 1_000, days,
                                midnight * 1000 + i * 1000 // fixes, 120 + i, 3)
                    for i in range(fixes))
    gps = nest("STRM", chars("TYPE", "lllllllSS"),
               ints("SCAL", "l", [[10_000_000], [10_000_000], [1000], [1000], [100], [1],
                                  [1000], [100], [1]]),
               klv("GPS9", "?", 32, fixes, rows))
    return nest("DEVC", ints("DVID", "L", [[1]]), chars("DVNM", "HERO11 Black"), gps)


def gopro_mp4(tmp: Path, payloads: list[bytes], udta: bytes = b"", name: str = "GX010001.MP4",
              seconds: int = 3) -> Path:
    video = write_video(tmp / "plain.mp4", 30 * seconds, 30.0)
    spec = TrackSpec("meta", sample_entry("gpmd"), 1000, [1000] * len(payloads), [])
    return add_track(video, tmp / name, spec, payloads, udta)


def raw_mp4(tmp: Path, raw: str) -> Path:
    return gopro_mp4(tmp, [(DATA / raw).read_bytes()], name=f"{raw}.mp4", seconds=1)


# ---- KLV layout: known answers -----------------------------------------------------------

def test_klv_padding_nesting_and_types() -> None:
    payload = nest("DEVC", chars("DVNM", "Cam"), ints("TSMP", "L", [[7]]),
                   klv("QNUM", "q", 4, 1, struct.pack(">i", -3 * 65536 - 32768)))
    (dev,) = parse_klv(payload)
    assert (dev.key, dev.type, dev.size, dev.repeat) == ("DEVC", "\0", 4, len(dev.data) // 4)
    items = parse_klv(dev.data)
    assert [k.key for k in items] == ["DVNM", "TSMP", "QNUM"]  # 'Cam' was padded by one byte
    assert numbers(items[1])[0, 0] == 7
    assert numbers(items[2])[0, 0] == -3.5


def test_gps9_type_structure() -> None:
    assert type_dtype("lllllllSS").itemsize == 32
    days = (T0.date() - datetime(2000, 1, 1).date()).days
    row = struct.pack(">lllllllHH", 481_234_567, 115_000_001, 520_123, 10_000, 1_000, days,
                      34_200_250, 123, 3)
    payload = nest("DEVC", nest("STRM", chars("TYPE", "lllllllSS"),
                                ints("SCAL", "l", [[10_000_000], [10_000_000], [1000], [1000],
                                                   [100], [1], [1000], [100], [1]]),
                                klv("GPS9", "?", 32, 1, row)))
    (s,), _ = streams(payload)
    assert s.key == "GPS9"
    np.testing.assert_allclose(s.values[0], [48.1234567, 11.5000001, 520.123, 10.0, 10.0, days,
                                             34_200.25, 1.23, 3], rtol=0, atol=1e-9)


def test_truncated_klv_is_an_error() -> None:
    payload = nest("DEVC", ints("TSMP", "L", [[7]]))
    with pytest.raises(ValueError, match="declares"):
        parse_klv(payload[:-2])


def test_gpsu_and_axes() -> None:
    assert gpsu_ns("260528093000.250") == int(T0.timestamp()) * 10**9 + 250_000_000
    # GoPro X left, Y back, Z up -> camera x right, y down, z forward
    np.testing.assert_array_equal(to_camera(np.array([[1.0, 2.0, 3.0]]), "ZXY"),
                                  [[-2.0, -1.0, -3.0]])
    np.testing.assert_array_equal(to_camera(np.array([[1.0, 2.0, 3.0]]), "YxZ"),
                                  [[2.0, -3.0, -1.0]])


def test_sample_offsets_from_chunks() -> None:
    # 5 samples in chunks of 2, 2, 1 (stsc: chunk 1 -> 2 per chunk, chunk 3 -> 1)
    got = sample_offsets(np.array([10, 20, 30, 40, 50]), np.array([100, 500, 900]),
                         np.array([[1, 2, 1], [3, 1, 1]]))
    np.testing.assert_array_equal(got, [100, 110, 500, 530, 900])


# ---- against mapillary_tools ---------------------------------------------------------------

def mapillary_info(path: Path) -> tuple[Any, Any]:  # mapillary_tools GoProInfo (gps, imu)
    with path.open("rb") as f:
        gps = mapillary.extract_gopro_info(f)
    with path.open("rb") as f:
        imu = mapillary.extract_gopro_info(f, telemetry_only=True)
    assert gps is not None and imu is not None
    return gps, imu


@pytest.mark.parametrize("raw", ["hero5.raw", "Fusion.raw", "hero6.raw"])
def test_real_payloads_match_mapillary_tools(tmp_path: Path, raw: str) -> None:
    mp4 = raw_mp4(tmp_path, raw)
    movie = open_movie(mp4)
    track = movie.track("gpmd")
    assert track is not None
    tel = read_gopro(movie, track)
    gps, imu = mapillary_info(mp4)
    assert len(tel.gps.media_ns) == len(gps.gps) > 10
    np.testing.assert_allclose(tel.gps.lat_deg, [p.lat for p in gps.gps], rtol=0, atol=1e-7)
    np.testing.assert_allclose(tel.gps.lon_deg, [p.lon for p in gps.gps], rtol=0, atol=1e-7)
    np.testing.assert_allclose(tel.gps.alt_m, [p.alt for p in gps.gps], rtol=0, atol=1e-6)
    np.testing.assert_allclose(tel.gps.media_ns / 1e9, [p.time for p in gps.gps], atol=1e-3)
    assert list(tel.gps.fix) == [p.fix.value for p in gps.gps]
    # mapillary_tools gives the channels as (z, x, y) = (ch0, ch1, ch2) when there is no ORIN;
    # ours are in the camera frame: x = -X, y = -Z, z = -Y
    assert imu.accl is not None and len(imu.accl) == len(tel.accel.media_ns)
    theirs = np.array([[a.z, a.x, a.y] for a in imu.accl])
    gopro_xyz = -tel.accel.values[:, [0, 2, 1]]  # X, Y, Z
    channel = {"hero5.raw": [2, 0, 1], "Fusion.raw": [1, 0, 2], "hero6.raw": [1, 0, 2]}[raw]
    sign = {"hero5.raw": [1, 1, 1], "Fusion.raw": [-1, 1, 1], "hero6.raw": [1, -1, 1]}[raw]
    np.testing.assert_allclose(gopro_xyz[:, channel] * sign, theirs, atol=1e-9)
    np.testing.assert_allclose(tel.accel.media_ns / 1e9, [a.time for a in imu.accl], atol=1e-3)


def test_hand_made_mp4_imports_and_matches_mapillary_tools(tmp_path: Path) -> None:
    udta = box("GPMF", nest("DEVC", chars("VFOV", "L")))  # GoPro's global settings box
    mp4 = gopro_mp4(tmp_path, [gopro_second(T0, s) for s in range(3)], udta=udta)
    assert detect([mp4]) == "gopro"
    report = import_recording([mp4], tmp_path / "out")
    assert report.ok
    s = read_session(tmp_path / "out")
    assert s.gnss is not None and s.frames is not None
    gps, _ = mapillary_info(mp4)
    np.testing.assert_allclose(s.gnss.lat_deg, [p.lat for p in gps.gps], rtol=0, atol=1e-7)
    np.testing.assert_allclose(s.gnss.lon_deg, [p.lon for p in gps.gps], rtol=0, atol=1e-7)
    # absolute time: GPSU of the first payload is T0 at media time 0
    t0 = int(T0.timestamp() * 1e9)
    np.testing.assert_allclose((s.gnss.t_ns - t0) / 1e9, [p.time for p in gps.gps], atol=1e-3)
    assert len(s.frames) == 90
    np.testing.assert_allclose((s.frames.t_ns[:3] - t0) / 1e9, [0, 1 / 30, 2 / 30], atol=1e-6)
    np.testing.assert_allclose(s.gnss.h_acc_m, 1.5 * 5.0)  # GPSP 150 = DOP 1.5
    codes = {p.code for p in report.problems}
    assert {"import.height_above_msl", "import.intrinsics_from_camera_mode",
            "import.accuracy_from_dop", "import.attitude_from_track"} <= codes
    k = s.intrinsics
    assert k is not None and k.distortion_model == "none"  # VFOV 'L' -> Linear, a pinhole
    assert k.fx == pytest.approx(32 / np.tan(np.radians(85.8 / 2)))
    # still, upright: gravity reads -9.81 on the camera's y (down) axis
    assert s.accel is not None
    np.testing.assert_allclose(s.accel.xyz.mean(axis=0), [0, -4101 / 418, 0], atol=1e-9)


def test_gps9_mp4_matches_mapillary_tools(tmp_path: Path) -> None:
    mp4 = gopro_mp4(tmp_path, [gps9_payload(s) for s in range(3)])
    report = import_recording([mp4], tmp_path / "out", ImportOptions(fov_deg=100.0))
    assert report.ok
    s = read_session(tmp_path / "out")
    assert s.gnss is not None
    gps, _ = mapillary_info(mp4)
    assert len(s.gnss) == len(gps.gps) == 30
    np.testing.assert_allclose(s.gnss.lat_deg, [p.lat for p in gps.gps], rtol=0, atol=1e-7)
    np.testing.assert_allclose(s.gnss.lon_deg, [p.lon for p in gps.gps], rtol=0, atol=1e-7)
    # each GPS9 fix's own UTC time, as mapillary_tools reads it
    np.testing.assert_allclose(s.gnss.t_ns / 1e9, [p.epoch_time for p in gps.gps], rtol=0,
                               atol=1e-3)
    np.testing.assert_allclose(s.gnss.h_acc_m, [p.precision / 100 * 5.0 for p in gps.gps])
    assert "import.intrinsics_from_fov" in {p.code for p in report.problems}
    assert "import.height_above_msl" not in {p.code for p in report.problems}  # no GPSA


def test_grav_and_cori_are_read(tmp_path: Path) -> None:
    def second(i: int) -> bytes:
        base = gopro_second(T0, i)[8:]  # the DEVC's items, without its header
        grav = nest("STRM", ints("SCAL", "h", [[32767]]), ints("GRAV", "h", [[0, 32767, 0]] * 30))
        cori = nest("STRM", ints("SCAL", "h", [[32767]]),
                    ints("CORI", "h", [[32767, 0, 0, 0]] * 30))
        return nest("DEVC", base, grav, cori)
    mp4 = gopro_mp4(tmp_path, [second(i) for i in range(2)])
    movie = open_movie(mp4)
    track = movie.track("gpmd")
    assert track is not None
    tel = read_gopro(movie, track)
    assert tel.grav is not None and tel.cori is not None
    assert tel.grav.values.shape == (60, 3) and tel.cori.values.shape == (60, 4)
    np.testing.assert_allclose(tel.grav.values, [[0, 1, 0]] * 60)
    np.testing.assert_allclose(tel.cori.values, [[1, 0, 0, 0]] * 60)
    np.testing.assert_array_equal(tel.grav.media_ns[29:31], [29 * 10**9 // 30, 10**9])
    assert len(tel.gps.media_ns) == 20  # the GPS stream still read beside them


# ---- refusals --------------------------------------------------------------------------------

def refused(sources: list[Path], out: Path) -> BundleError:
    with pytest.raises(BundleError) as exc:
        import_recording(sources, out)
    assert not out.exists()
    assert not [p for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.partial")]
    return exc.value


def test_no_fix(tmp_path: Path) -> None:
    err = refused([raw_mp4(tmp_path, "hero6.raw")], tmp_path / "out")
    assert err.code == "import.no_gps_fix" and "0 of 17" in str(err)
    err = refused([gopro_mp4(tmp_path, [gopro_second(T0, s, fix=0) for s in range(3)])],
                  tmp_path / "out")
    assert err.code == "import.no_gps_fix"


def test_truncated(tmp_path: Path) -> None:
    mp4 = gopro_mp4(tmp_path, [gopro_second(T0, s) for s in range(3)])
    data = mp4.read_bytes()
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(data[: len(data) // 2])  # inside mdat: no moov
    err = refused([cut], tmp_path / "out")
    assert err.code == "import.mp4_truncated" and "mdat" in str(err)
    cut.write_bytes(data[:-40])  # inside moov
    assert refused([cut], tmp_path / "out").code == "import.mp4_truncated"


def test_no_telemetry_small_and_large(tmp_path: Path) -> None:
    plain = write_video(tmp_path / "plain.mp4", 10)
    err = refused([plain], tmp_path / "out")
    assert err.code == "import.no_telemetry" and "mp4v" in str(err)
    n = 36_000  # 10 minutes at 60 fps, 8 GB of mdat that is never read
    spec = TrackSpec("vide", visual_entry("hvc1", 1920, 1080), 60_000, [1000] * n,
                     [222_222] * n)
    big = sparse_movie(tmp_path / "big.mp4", 8 * 10**9, [(spec, None)])
    started = time.perf_counter()
    err = refused([big], tmp_path / "out")
    assert err.code == "import.no_telemetry"
    assert time.perf_counter() - started < 5.0


def test_not_an_mp4_and_bad_payload(tmp_path: Path) -> None:
    fake = tmp_path / "notes.mp4"
    fake.write_text("hello, this is not a video at all\n" * 10)
    assert refused([fake], tmp_path / "out").code == "import.mp4_unreadable"
    broken = nest("DEVC", b"STRM\0\x04\0\x10" + b"\0" * 8)  # STRM: 64 bytes said, 8 given
    mp4 = gopro_mp4(tmp_path, [broken, gopro_second(T0, 1)])
    err = refused([mp4], tmp_path / "out")
    assert err.code == "import.bad_telemetry" and "payload 0" in str(err)


def test_unknown_lens_needs_fov(tmp_path: Path) -> None:
    mp4 = gopro_mp4(tmp_path, [gopro_second(T0, s, lens="H") for s in range(3)])
    err = refused([mp4], tmp_path / "out")
    assert err.code == "import.no_intrinsics" and "HyperView" in str(err)
