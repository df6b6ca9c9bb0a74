"""``hdmap process BUNDLE... --map URL`` goes through the same application layer as the
workers: on bundle directories and on their zips, against SQLite and PostGIS, it makes the
same map as the service's jobs; ``--dry-run`` writes nothing. (The simulator's oracle is
the perception plug-in here, for speed: what is compared is everything after it.)"""

from __future__ import annotations

import json
import shutil
import sqlite3
import subprocess
from pathlib import Path
from typing import Any

import httpx
import pytest

from hdmap.lab.sim.session import SimOptions
from hdmap.lab.sim.truth import map_objects
from hdmap.lab.sim.world import WorldSpec
from hdmap.lab.sim.write import simulate
from hdmap.store.open import open_store
from tests.integration.conftest import ADMIN_URL
from tests.integration.stack import HDMAP, REPO, Stack, fresh_pg, stack

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    root = tmp_path_factory.mktemp("proc-sim")
    res = simulate(root / "sim", SimOptions(sessions=4, seed=3, fps=5.0, duration_s=25.0,
                                            render=False, train_every=0),
                   WorldSpec(n_avenues=2, n_streets=2, n_added=4, n_removed=4, seed=3))
    order = sorted(res.sessions, key=lambda s: s.t0_ns)
    dirs = [res.bundle(s) for s in order]
    zips = [Path(shutil.make_archive(str(root / s.session_id), "zip", d))
            for s, d in zip(order, dirs, strict=True)]
    return {"root": root, "sim": root / "sim", "dirs": dirs, "zips": zips,
            "survey": root / "sim" / "truth" / "hdmap_before.geojson"}


def _env(sim: dict[str, Any]) -> dict[str, str]:
    import os

    base = {k: v for k, v in os.environ.items() if not k.startswith("HDMAP_")}
    return {**base, "HDMAP_PERCEPTION": "hdmap.lab.demo:oracle_perception",
            "HDMAP_SIM_DIR": str(sim["sim"]), "PYTHONPATH": str(REPO)}


def _map(url: str) -> list[tuple[str, str, str, float, float]]:
    return sorted((o.object_id, o.cls, o.status, round(o.llh[0], 9), round(o.llh[1], 9))
                  for o in open_store(url).all_objects())


def _cli(sim: dict[str, Any], paths: list[Path], url: str, *extra: str) -> dict[str, Any]:
    out = subprocess.run([*HDMAP, "process", *map(str, paths), "--map", url, "--json",
                          *extra], env=_env(sim), cwd=REPO, capture_output=True, timeout=600)
    assert out.returncode == 0, out.stderr.decode()[-3000:]
    doc: dict[str, Any] = json.loads(out.stdout)
    return doc


@pytest.fixture(scope="module")
def worker_map(sim: dict[str, Any], tmp_path_factory: pytest.TempPathFactory) -> list[Any]:
    """The map the service makes from the same bundles, uploaded in recording order."""
    data = tmp_path_factory.mktemp("proc-svc")
    env = {"HDMAP_PERCEPTION": "hdmap.lab.demo:oracle_perception",
           "HDMAP_SIM_DIR": str(sim["sim"])}
    open_store(str(data / "map.sqlite")).import_objects(map_objects(sim["survey"]))
    with stack(data, env) as s:
        key = s.key("device", "proc-phone")
        for z in sim["zips"]:
            sid = z.stem
            r = httpx.post(f"{s.url}/v1/bundles", params={"session_id": sid},
                           content=z.read_bytes(), headers={"Authorization": f"Bearer {key}"},
                           timeout=60)
            assert r.status_code == 201, r.text
            job = s.wait_job(r.json()["job_id"])
            assert job["state"] == "succeeded", job
    return _map(str(data / "map.sqlite"))


def test_process_dirs_on_sqlite_and_zips_on_postgis_match_the_workers(
        sim: dict[str, Any], worker_map: list[Any], tmp_path: Path) -> None:
    db = tmp_path / "map.sqlite"
    open_store(str(db)).import_objects(map_objects(sim["survey"]))
    doc = _cli(sim, sim["dirs"], str(db))
    assert [r["session_id"] for r in doc["sessions"]] == [d.name for d in sim["dirs"]]
    assert all(r["applied"] for r in doc["sessions"])
    assert _map(str(db)) == worker_map
    assert any(r["adds"] or r["deletes"] for r in doc["sessions"])  # the map did change
    with fresh_pg(ADMIN_URL) as pg:
        open_store(pg).import_objects(map_objects(sim["survey"]))
        _cli(sim, sim["zips"], pg)
        assert _map(pg) == worker_map


def test_dry_run_writes_nothing(sim: dict[str, Any], tmp_path: Path) -> None:
    db = tmp_path / "map.sqlite"
    open_store(str(db)).import_objects(map_objects(sim["survey"]))
    before = _map(str(db))
    doc = _cli(sim, sim["dirs"][:1], str(db), "--dry-run")
    assert doc["dry_run"] is True and doc["sessions"][0]["applied"] is False
    assert doc["sessions"][0]["keeps"] > 0
    assert _map(str(db)) == before
    with sqlite3.connect(db) as c:
        assert c.execute("SELECT count(*) FROM map_revisions").fetchone()[0] == 0


def test_a_log_that_cannot_be_processed_gets_its_code(sim: dict[str, Any], tmp_path: Path,
                                                      real_data: Path) -> None:
    out = subprocess.run([*HDMAP, "process", str(real_data / "gnsslogger" / "pixel6.txt"),
                          "--map", str(tmp_path / "m.sqlite"), "--json"], env=_env(sim),
                         cwd=REPO, capture_output=True, timeout=300)
    assert out.returncode == 1
    doc = json.loads(out.stdout)
    assert doc["sessions"][0]["error"]["code"] == "bundle.not_processable"
    assert b"Traceback" not in out.stderr


def test_a_photo_folder_is_imported_and_processed_with_the_bundled_models(
        tmp_path: Path, real_data: Path) -> None:
    """Real phone photos (OpenSfM's berlin, EXIF GPS; the Mapillary app's
    MAPGPSAccuracyMeters 5 m, under the default limit of 8 m) converted on the fly, perceived
    by the bundled detectors: the people on the square are found (dynamic obstacles, never
    map objects); nothing is added."""
    import os

    env = {k: v for k, v in os.environ.items() if not k.startswith("HDMAP_")}
    env |= {"PYTHONPATH": str(REPO), "HDMAP_DATA_DIR": str(tmp_path / "data")}
    db = tmp_path / "m.sqlite"
    out = subprocess.run([*HDMAP, "process", str(real_data / "phone-photos"), "--map", str(db),
                          "--json"], env=env, cwd=REPO, capture_output=True, timeout=600)
    assert out.returncode == 0, out.stderr.decode()[-3000:]
    (row,) = json.loads(out.stdout)["sessions"]
    # without --evidence no image is kept anywhere (the map is all it writes)
    assert not list((tmp_path / "data").rglob("*.jpg"))
    assert row["bundle"] == str(real_data / "phone-photos") and row["applied"]
    assert row["counts"]["keyframes"] == 3 and row["counts"]["detections"] >= 1
    assert row["adds"] == [] and row["deletes"] == []
    codes = [w["code"] for w in row["warnings"]]
    # the app's accuracy is read (not GPSDOP 5 x 5 m = 25 m, which the limit would drop)
    assert "import.accuracy_from_dop" not in codes
    assert "frames.none_accurate_enough" not in codes
    assert row["warnings_total"] == len(codes) == row["counts"]["warnings"]
    # with --evidence the images go to the data dir's blob store, as the workers keep them
    out = subprocess.run([*HDMAP, "process", str(real_data / "phone-photos"), "--map",
                          str(tmp_path / "me.sqlite"), "--json", "--evidence", "--data-dir",
                          str(tmp_path / "kept")], env=env, cwd=REPO, capture_output=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr.decode()[-3000:]
    sid = json.loads(out.stdout)["sessions"][0]["session_id"]
    kept = tmp_path / "kept" / "blobs" / "evidence" / sid
    assert (kept / "index.json").is_file() and list(kept.glob("*.jpg")), sorted(
        p.relative_to(tmp_path) for p in (tmp_path / "kept").rglob("*"))
    # at a limit under the photos' 5 m every photo is dropped: no keyframe, and the reason
    out = subprocess.run([*HDMAP, "process", str(real_data / "phone-photos"), "--map",
                          str(tmp_path / "m4.sqlite"), "--json"],
                         env={**env, "HDMAP_MAX_H_ACC_M": "4"}, cwd=REPO,
                         capture_output=True, timeout=600)
    assert out.returncode == 0, out.stderr.decode()[-3000:]
    (row,) = json.loads(out.stdout)["sessions"]
    assert row["counts"]["keyframes"] == 0 and row["counts"]["inaccurate_frames"] == 3
    assert "frames.none_accurate_enough" in [w["code"] for w in row["warnings"]]
    # photos without GPS: the importer's code, nothing processed
    bad = tmp_path / "nogps"
    bad.mkdir()
    import cv2
    import numpy as np

    cv2.imwrite(str(bad / "a.jpg"), np.zeros((48, 64, 3), np.uint8))
    cv2.imwrite(str(bad / "b.jpg"), np.zeros((48, 64, 3), np.uint8))
    out = subprocess.run([*HDMAP, "process", str(bad), "--map", str(db), "--json"], env=env,
                         cwd=REPO, capture_output=True, timeout=300)
    assert out.returncode == 1
    assert json.loads(out.stdout)["sessions"][0]["error"]["code"] == "import.photo_no_gps"


def test_a_video_with_a_gpx_beside_it_is_processed(tmp_path: Path) -> None:
    """``hdmap process clip.mp4 --fov-deg F`` finds clip.gpx beside it, imports and processes
    the pair with the bundled models; without --fov-deg it gets the importer's code."""
    import os
    from datetime import UTC, datetime

    from tests.mp4_build import drive_north, gpx, with_creation, write_video

    t0 = datetime(2026, 5, 28, 9, 30, tzinfo=UTC)
    clip = with_creation(write_video(tmp_path / "plain.mp4", 90, 30.0, (320, 240)),
                         tmp_path / "clip.mp4", int(t0.timestamp()))
    (tmp_path / "clip.gpx").write_text(gpx(drive_north(t0, 5, start_s=-1.0)))
    env = {k: v for k, v in os.environ.items() if not k.startswith("HDMAP_")}
    env |= {"PYTHONPATH": f"{REPO / 'src'}{os.pathsep}{REPO}"}  # this checkout's hdmap
    db = tmp_path / "m.sqlite"
    out = subprocess.run([*HDMAP, "process", str(clip), "--map", str(db), "--fov-deg", "90",
                          "--json"], env=env, cwd=REPO, capture_output=True, timeout=600)
    assert out.returncode == 0, out.stderr.decode()[-3000:]
    (row,) = json.loads(out.stdout)["sessions"]
    assert row["bundle"] == str(clip) and row["applied"] and row["counts"]["keyframes"] >= 1
    codes = [w["code"] for w in row["warnings"]]
    assert "import.clock_offset_assumed" in codes and "import.intrinsics_from_fov" in codes
    out = subprocess.run([*HDMAP, "process", str(clip), "--map", str(db), "--json"], env=env,
                         cwd=REPO, capture_output=True, timeout=300)
    assert out.returncode == 1
    assert json.loads(out.stdout)["sessions"][0]["error"]["code"] == "import.no_intrinsics"


def _upload_photos(s: Stack, tmp_path: Path, real_data: Path) -> dict[str, Any]:
    """``hdmap upload --json`` of the real berlin photos to ``s``; its one upload row."""
    key = s.key("device", "photo-phone")
    done = subprocess.run([*HDMAP, "upload", str(real_data / "phone-photos"), "--api", s.url,
                           "--key", key, "--json"],
                          env={**s.env, "HDMAP_CLIENT_STATE": str(tmp_path / "state")},
                          cwd=REPO, capture_output=True, timeout=600)
    assert done.returncode == 0, (done.stdout, done.stderr[-3000:], s.logs())
    (up,) = json.loads(done.stdout)["uploads"]
    assert isinstance(up, dict)
    return up


def test_hdmap_upload_takes_a_photo_folder(tmp_path: Path, real_data: Path) -> None:
    """``hdmap upload`` converts a recording (the real berlin photos) before the tus upload;
    the job runs the bundled models on them and succeeds."""
    data = tmp_path / "data"
    with stack(data) as s:
        up = _upload_photos(s, tmp_path, real_data)
        assert up["bundle"] == str(real_data / "phone-photos")
        assert up["job"]["state"] == "succeeded", up
        assert up["job"]["result"]["counts"]["keyframes"] == 3
        # the importer's assumptions are the job's warnings, as hdmap validate lists them
        with s.client() as c:
            job = c.get(f"/jobs/{up['job_id']}").json()
        res = job["result"]
        codes = {w["code"] for w in res["warnings"]}
        assert {"import.height_above_msl", "import.intrinsics_from_exif",
                "import.level_mount"} <= codes, res["warnings"]
        assert "import.accuracy_from_dop" not in codes  # MAPGPSAccuracyMeters read
        assert not {c for c in codes if c.startswith("frames.")}
        assert res["warnings_total"] == len(res["warnings"]) == job["counts"]["warnings"]
        msl = next(w for w in res["warnings"] if w["code"] == "import.height_above_msl")
        assert msl["file"] == "gnss.csv" and msl["hint"] and msl["message"]
        assert up["job"]["result"]["warnings"] == res["warnings"]


def test_an_upload_without_an_accurate_frame_succeeds_with_a_warning(
        tmp_path: Path, real_data: Path) -> None:
    """The same photos under an accuracy limit of 4 m (their accuracy is 5 m): every frame
    is dropped, so the job maps nothing, and says why."""
    with stack(tmp_path / "data", {"HDMAP_MAX_H_ACC_M": "4"}) as s:
        up = _upload_photos(s, tmp_path, real_data)
        with s.client() as c:
            job = c.get(f"/jobs/{up['job_id']}").json()
    assert job["state"] == "succeeded" and job["error"] is None, job
    assert job["counts"]["keyframes"] == 0 and job["counts"]["inaccurate_frames"] == 3
    res = job["result"]
    assert res["adds"] == [] and res["deletes"] == []
    (w,) = [w for w in res["warnings"] if w["code"] == "frames.none_accurate_enough"]
    assert "all 3 placed frames" in w["message"] and "4 m" in w["message"]
    assert "HDMAP_MAX_H_ACC_M" in w["hint"] and w["file"] == "gnss.csv"
