"""The phone collector (/collect) in headless Chromium against real ``hdmap serve`` and
``hdmap worker`` processes (tests/integration/stack.py, embedded default).

Chromium gets a fake camera (``--use-fake-device-for-media-stream``); location, absolute
orientation and the accelerometer are overridden through the DevTools protocol
(``Emulation.setGeolocationOverride``, ``Emulation.setSensorOverrideReadings``) every 250 ms
along a simulated drive: a curve at 10 m/s through Calgary with the phone in a windscreen
mount (landscape, top edge left) looking along the road. The page records 20 s; its upload
is throttled (``Network.emulateNetworkConditions``), cut (offline) and resumed, the page is
reloaded mid-upload and finishes from the bundle in IndexedDB; the stored blob then
validates (``hdmap validate``), its GNSS track and headings are the injected ones, and its
job ends ``succeeded``. Screenshots go to $HDMAP_ARTIFACTS (default tests/artifacts/).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import subprocess
import sys
import tempfile
import time
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from pyproj import Geod
from scipy.spatial.transform import Rotation

from tests.browser.conftest import CHROMIUM, PageLog, sync_api

pytest.importorskip("hdmap.api.app", reason="the API is not built yet")

from hdmap.geo.frames import NED_FROM_ENU, body_from_camera
from hdmap.geo.rotations import matrix_from_quat
from tests.integration.stack import Stack, free_port, stack

pytestmark = pytest.mark.integration

START_LLH = (51.0466, -114.0719, 1048.0)
SPEED_MPS = 10.0
TURN_DEG_PER_S = 2.0  # the road bends left: heading 90 -> 50 degrees over 20 s
STEP_S = 0.25
LAN_NAME = "phone-lab.test"  # resolved to 127.0.0.1 by Chromium
RECORD_S = 20.0
ENU_FROM_NED = NED_FROM_ENU.T
GEOD = Geod(ellps="WGS84")
#: the rear camera in landscape_top_left (docs/conventions.md): camera x = body -y,
#: camera y = body -x, camera z = body -z; columns are the camera's axes in the body frame
BODY_FROM_CAMERA_LTL = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def enu_from_body(heading_deg: float) -> np.ndarray:
    """The phone upright and level in landscape_top_left, its camera along ``heading_deg``
    (clockwise from north), written from the convention table, not from hdmap's code."""
    h = math.radians(heading_deg)
    ned_from_camera = np.array([[-math.sin(h), 0.0, math.cos(h)],
                                [math.cos(h), 0.0, math.sin(h)],
                                [0.0, 1.0, 0.0]])  # columns: image right, image down, forward
    return ENU_FROM_NED @ ned_from_camera @ BODY_FROM_CAMERA_LTL.T


@dataclass
class Drive:
    """The simulated drive: each override sent, with the wall time it was sent at."""

    t0: float = 0.0
    sent: list[dict[str, Any]] = field(default_factory=list)
    lat: float = START_LLH[0]
    lon: float = START_LLH[1]

    def heading(self, t_s: float) -> float:
        return 90.0 - TURN_DEG_PER_S * t_s

    def step(self, cdp: Any) -> None:
        now = time.time()
        if not self.sent:
            self.t0 = now
        t_s = now - self.t0
        if self.sent:
            dt = now - self.sent[-1]["wall_s"]
            self.lon, self.lat, _ = GEOD.fwd(self.lon, self.lat, self.heading(t_s),
                                             SPEED_MPS * dt)
        heading = self.heading(t_s)
        x, y, z, w = Rotation.from_matrix(enu_from_body(heading)).as_quat()
        cdp.send("Emulation.setGeolocationOverride", {
            "latitude": self.lat, "longitude": self.lon, "altitude": START_LLH[2],
            "accuracy": 3.0, "altitudeAccuracy": 5.0, "speed": SPEED_MPS,
            "heading": heading % 360})
        cdp.send("Emulation.setSensorOverrideReadings", {
            "type": "absolute-orientation",
            "reading": {"quaternion": {"x": x, "y": y, "z": z, "w": w}}})
        # gravity only: the phone stands upright, body +x points up in landscape_top_left
        cdp.send("Emulation.setSensorOverrideReadings", {
            "type": "accelerometer", "reading": {"xyz": {"x": 9.80665, "y": 0.0, "z": 0.0}}})
        self.sent.append({"wall_s": now, "lat": self.lat, "lon": self.lon,
                          "heading": heading, "q_xyzw": (x, y, z, w)})

    def run(self, page: Any, cdp: Any, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.step(cdp)
            page.wait_for_timeout(STEP_S * 1000)


@pytest.fixture(scope="module")
def served() -> Iterator[Stack]:
    with tempfile.TemporaryDirectory(prefix="hdmap-collect-") as tmp, \
            stack(Path(tmp) / "data", workers=1) as s:
        yield s


@pytest.fixture(scope="module")
def chromium() -> Iterator[Any]:
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=[
            "--no-sandbox", "--use-fake-device-for-media-stream",
            "--use-fake-ui-for-media-stream",
            f"--host-resolver-rules=MAP {LAN_NAME} 127.0.0.1"])  # a server "on the network"
        try:
            yield b
        finally:
            b.close()


@dataclass
class Phone:
    page: Any
    cdp: Any
    context: Any
    log: PageLog
    patches: list[dict[str, str]] = field(default_factory=list)


@contextmanager
def open_phone(chromium: Any, base: str) -> Iterator[Phone]:
    context = chromium.new_context(
        viewport={"width": 420, "height": 900}, device_scale_factor=1, base_url=base,
        permissions=["geolocation", "camera", "accelerometer", "gyroscope", "magnetometer"])
    context.add_init_script("self.hdmapCollectChunkBytes = 64 * 1024;")  # many PATCHes
    page = context.new_page()
    cdp = context.new_cdp_session(page)
    for sensor in ("absolute-orientation", "accelerometer"):
        cdp.send("Emulation.setSensorOverrideEnabled", {"enabled": True, "type": sensor})
    # a headless browser refuses the screen wake lock unless the permission is granted
    context_id = cdp.send("Target.getTargetInfo")["targetInfo"]["browserContextId"]
    cdp.send("Browser.setPermission", {"permission": {"name": "screen-wake-lock"},
                                       "setting": "granted", "origin": base,
                                       "browserContextId": context_id})
    log = PageLog()
    phone = Phone(page, cdp, context, log)
    page.on("console", lambda m: log.errors.append(f"console: {m.text}")
            if m.type == "error" else None)
    page.on("pageerror", lambda e: log.errors.append(f"pageerror: {e}"))
    page.on("request", lambda r: log.requests.append(f"{r.method} {r.url}"))
    page.on("request", lambda r: phone.patches.append(r.headers)
            if r.method == "PATCH" else None)
    try:
        yield phone
    finally:
        context.close()


@pytest.fixture
def phone(chromium: Any, served: Stack) -> Iterator[Phone]:
    with open_phone(chromium, served.url) as p:
        yield p


def throttle(cdp: Any, offline: bool = False, upload_bps: float = 100_000) -> None:
    cdp.send("Network.enable")
    cdp.send("Network.emulateNetworkConditions", {
        "offline": offline, "latency": 20, "downloadThroughput": -1,
        "uploadThroughput": upload_bps})


def sessions(page: Any) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = page.evaluate(
        "() => window.hdmapCollect.sessions().then(a => a.map(s => ({id: s.id, "
        "state: s.state, job_state: s.job_state || null, job_id: s.job_id || null, "
        "upload_url: s.upload_url || null, zip_bytes: s.zip_bytes || 0, "
        "zip_ms: s.zip_ms || 0, frames: s.frames || 0})))")
    return out


def sent_bytes(page: Any, sid: str) -> int:
    v = page.evaluate(f"() => {{ const li = document.querySelector('li[data-session=\"{sid}\"]');"
                      " return li && li.dataset.sent ? Number(li.dataset.sent) : 0; }")
    return int(v)


def mark(what: str) -> None:
    print(f"{time.strftime('%H:%M:%S')} {what}", flush=True)


def wait_for(what: str, fn: Any, timeout_s: float, page: Any) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        got = fn()
        if got:
            return got
        page.wait_for_timeout(200)
    raise AssertionError(f"timed out waiting for {what}")


def stored_bundle(served: Stack, sid: str) -> Path:
    """The zip the service kept for the session (embedded default: DIR/blobs/bundles/SID/)."""
    with served.client("device", "phone-1") as c:
        r = c.get(f"/sessions/{sid}")
        assert r.status_code == 200, r.text
    found = sorted((served.data_dir / "blobs" / "bundles" / sid).glob("*.zip"))
    assert len(found) == 1, found
    return found[0]


def manifest_of(path: Path) -> dict[str, Any]:
    with zipfile.ZipFile(path) as z:
        doc: dict[str, Any] = json.loads(z.read("manifest.json"))
    return doc


def read_csv(z: zipfile.ZipFile, name: str) -> list[dict[str, str]]:
    return list(csv.DictReader(io.StringIO(z.read(name).decode())))


def test_record_upload_cut_reload_and_the_job_succeeds(
        served: Stack, phone: Phone, artifacts: Path) -> None:
    page, cdp = phone.page, phone.cdp
    key = served.key("device", "phone-1")
    drive = Drive()
    drive.step(cdp)  # a fix and an orientation before the page asks for them
    page.goto("/collect")
    page.evaluate("window.hdmapCollect.ready")
    page.fill("#key", key)
    page.click("#key-save")
    # checked with the server before it is kept
    page.wait_for_function("() => document.getElementById('key-state').textContent"
                           ".includes('accepted by the server (device, device phone-1)')")
    assert "key saved" in page.locator("#key-state").inner_text()
    page.select_option("#mount", "landscape_top_left")
    mark("start")
    page.click("#start")
    page.wait_for_function("() => window.hdmapCollect.recording() !== null")
    t_start = time.time()
    drive.run(page, cdp, RECORD_S / 2)
    live = page.evaluate("window.hdmapCollect.recording()")
    assert live["orientation"] == "AbsoluteOrientationSensor"
    assert live["frames"] >= 10 and live["fixes"] >= 10, live
    assert page.locator("#speed").inner_text() == "36 km/h"
    assert page.locator("#accuracy").inner_text() == "+-3.0 m"
    assert page.locator("#wake").inner_text() == "kept on"
    assert "Recording." in page.locator("#status").inner_text()
    page.screenshot(path=str(artifacts / "collect-recording.png"))
    # the browser lets go of the screen wake lock when the page is hidden (headless Chromium
    # never hides it: the lock is released from the page); seen again, the page takes a new one
    assert page.evaluate("window.hdmapCollect.wakeLock() !== null")
    page.evaluate("window.hdmapCollect.wakeLock().release()")
    page.wait_for_function("() => window.hdmapCollect.wakeLock() === null")
    assert page.locator("#wake").inner_text() == "released"
    page.evaluate("document.visibilityState === 'visible' && "
                  "document.dispatchEvent(new Event('visibilitychange'))")
    page.wait_for_function("() => window.hdmapCollect.wakeLock() !== null")
    assert page.locator("#wake").inner_text() == "kept on"
    drive.run(page, cdp, RECORD_S / 2)
    t_stop = time.time()
    throttle(cdp, upload_bps=60_000)  # about 20 s for the bundle: time to cut it
    page.click("#stop")
    sid = wait_for("the upload to start", lambda: next(
        (s["id"] for s in sessions(page) if s["state"] == "uploading"
         and sent_bytes(page, s["id"]) > 0), None), 30, page)
    first = sessions(page)[0]
    size = first["zip_bytes"]
    assert size > 300_000, size
    mark(f"uploading {size} bytes, {first['frames']} frames, zipped in {first['zip_ms']} ms")

    # the link drops: nothing moves, the page says so; it comes back and the upload resumes
    throttle(cdp, offline=True)
    wait_for("the page to notice", lambda: sessions(page)[0]["state"] == "waiting", 30, page)
    held = sent_bytes(page, sid)
    mark(f"offline at {held} bytes")
    page.wait_for_timeout(3000)
    assert sessions(page)[0]["state"] == "waiting"
    with served.client("device", "phone-1") as c:
        url = sessions(page)[0]["upload_url"]
        head = c.head(url, headers={"Tus-Resumable": "1.0.0"})
        offset_offline = int(head.headers["Upload-Offset"])
    assert 0 < offset_offline < size
    throttle(cdp, offline=False, upload_bps=60_000)
    wait_for("the upload to resume", lambda: sent_bytes(page, sid) > held + 64 * 1024, 30, page)

    # the tab is reloaded mid-upload: the page finds the bundle and the upload URL again
    mark("resumed")
    before_reload = len(phone.patches)
    page.reload()
    page.evaluate("window.hdmapCollect.ready")
    throttle(cdp, offline=False, upload_bps=-1)
    done = wait_for("the job to end", lambda: next(
        (s for s in sessions(page) if s["id"] == sid and s["job_state"] in (
            "succeeded", "failed", "cancelled")), None), 180, page)
    mark(f"job {done['job_state']}")
    page.wait_for_selector(f'li[data-session="{sid}"][data-job-state="succeeded"]',
                           timeout=10_000)
    page.locator("#uploads").scroll_into_view_if_needed()
    page.screenshot(path=str(artifacts / "collect-done.png"), full_page=True)
    with served.client("device", "phone-1") as c:  # the API's own word on it
        job = c.get(f"/jobs/{done['job_id']}").json()
    assert job["state"] == "succeeded", (job, served.logs())

    # one upload, created once, resumed from where it was (never from 0 after the reload)
    posts = [r for r in phone.log.requests if r.startswith("POST ") and "/v1/uploads" in r]
    assert len(posts) == 1, posts
    offsets_after = [int(h["upload-offset"]) for h in phone.patches[before_reload:]]
    assert offsets_after and min(offsets_after) >= offset_offline, offsets_after
    assert any(r.startswith("HEAD ") for r in phone.log.requests)

    # the stored bundle validates, with the browser's warnings and no error
    path = stored_bundle(served, sid)
    out = subprocess.run([sys.executable, "-m", "hdmap", "validate", str(path), "--json"],
                         capture_output=True, text=True, timeout=120, env=served.env)
    assert out.returncode == 0, out.stdout + out.stderr
    report = json.loads(out.stdout)
    mark("validated")
    codes = {p["code"] for p in report["problems"]}
    assert {"browser.estimated_intrinsics", "browser.orientation_reference"} <= codes, codes
    # Chromium gives captureTime; a loaded machine may deliver a few frames without one
    without = manifest_of(path)["browser"]["frames_without_capture_time"]
    assert ("browser.frame_timing" in codes) == (without > 0) and without <= 8, without
    assert all(p["severity"] == "warning" for p in report["problems"]), report["problems"]

    with zipfile.ZipFile(path) as z:
        manifest = json.loads(z.read("manifest.json"))
        intr = json.loads(z.read("intrinsics.json"))
        gnss = read_csv(z, "gnss.csv")
        orient = read_csv(z, "orientation.csv")
        frames = read_csv(z, "frames.csv")
        accel = read_csv(z, "accel.csv")
        names = set(z.namelist())
    assert manifest["session_id"] == sid and manifest["camera"]["mount"] == "landscape_top_left"
    assert manifest["browser"]["orientation_source"] == "AbsoluteOrientationSensor"
    width, height = intr["width"], intr["height"]
    assert manifest["browser"]["track_settings"]["width"] == width  # the fake camera's
    assert manifest["browser"]["track_settings"]["height"] == height
    fx = max(width, height) / 2 / math.tan(math.radians(66 / 2))  # the page's default FOV
    assert intr["fx"] == intr["fy"] == pytest.approx(fx, abs=1e-3)
    assert (intr["cx"], intr["cy"]) == (width / 2, height / 2)
    assert len(frames) >= 0.8 * RECORD_S * 2 and all(f["file"] in names for f in frames)
    assert len(accel) >= 10 and float(accel[0]["x"]) == pytest.approx(9.80665, abs=0.1)  # rounded

    # GNSS: every row is an injected fix (9 decimals), in order, stamped when it was sent
    sent = drive.sent
    by_pos = {(round(s["lat"], 9), round(s["lon"], 9)): s for s in sent}
    during = [s for s in sent if t_start <= s["wall_s"] <= t_stop]
    assert len(during) >= RECORD_S / STEP_S / 2  # the test kept up (the CPU is shared)
    assert len(gnss) >= 0.9 * len(during), (len(gnss), len(during))
    last_i = -1
    for row in gnss:
        pos = (round(float(row["lat_deg"]), 9), round(float(row["lon_deg"]), 9))
        assert pos in by_pos, row
        s = by_pos[pos]
        i = sent.index(s)
        assert i > last_i
        last_i = i
        assert abs(int(row["t_ns"]) / 1e9 - s["wall_s"]) < 0.5  # one clock: Unix ns
        assert float(row["height_m"]) == START_LLH[2] and float(row["h_acc_m"]) == 3.0
    assert int(gnss[-1]["t_ns"]) / 1e9 < t_stop + 1

    # headings: each stored quaternion is an injected one (Chromium rounds its readings) and
    # the camera heading hdmap's own conventions make of it is the injected road heading
    inj = Rotation.from_quat([s["q_xyzw"] for s in sent])
    got = np.array([[float(r[k]) for k in ("qw", "qx", "qy", "qz")] for r in orient])
    assert len(got) >= 10
    stored = Rotation.from_quat(got[:, [1, 2, 3, 0]])
    b_c = body_from_camera("landscape_top_left")
    for k in range(len(got)):
        err_deg = np.degrees((inj * stored[k].inv()).magnitude())
        j = int(np.argmin(err_deg))
        assert err_deg[j] < 0.2, (k, err_deg[j])
        ned_from_camera = NED_FROM_ENU @ matrix_from_quat(got[k]) @ b_c
        fwd = ned_from_camera[:, 2]
        heading = math.degrees(math.atan2(fwd[1], fwd[0]))
        assert (heading - sent[j]["heading"] + 180) % 360 - 180 == pytest.approx(0, abs=0.2)
    # the browser logs each request refused while offline; nothing else may be logged
    assert all("ERR_INTERNET_DISCONNECTED" in e for e in phone.log.errors), phone.log.errors


def test_the_page_opens_offline_once_loaded(served: Stack, phone: Phone) -> None:
    page = phone.page
    page.goto("/collect")
    page.evaluate("window.hdmapCollect.ready")
    page.wait_for_function("() => navigator.serviceWorker.controller !== null || "
                           "navigator.serviceWorker.ready.then(() => true)")
    page.evaluate("navigator.serviceWorker.ready")
    page.reload()  # now controlled by the worker, which has cached the files
    page.evaluate("window.hdmapCollect.ready")
    assert page.evaluate("navigator.serviceWorker.controller !== null")
    phone.context.set_offline(True)
    try:
        response = page.reload()
        assert response is not None and response.from_service_worker
        page.evaluate("window.hdmapCollect.ready")
        assert page.locator("h1").inner_text() == "hdmap collector"
        assert page.evaluate("typeof tus.Upload === 'function' && typeof fflate.zipSync === "
                             "'function'")  # the vendored scripts came from the cache too
        reached = page.evaluate("fetch('/healthz').then(() => true, () => false)")
        assert reached is False  # and the network really was gone
    finally:
        phone.context.set_offline(False)


def test_scan_key_where_the_browser_has_barcode_detector(served: Stack, phone: Phone) -> None:
    """Android Chrome's BarcodeDetector reads the key's QR code with the rear camera. Desktop
    Chromium has none, so a stand-in (an init script) "sees" a QR code holding the
    /collect#key= URL in the fake camera's picture; without it there is no Scan key button."""
    page = phone.page
    key = served.key("device", "phone-1")
    page.goto("/collect")
    page.evaluate("window.hdmapCollect.ready")
    assert page.evaluate("'BarcodeDetector' in self") is False
    assert page.locator("#key-scan").is_hidden()
    qr = f"{served.url}/collect#key={key}"
    page.add_init_script("self.BarcodeDetector = class { static async getSupportedFormats() "
                         "{ return ['qr_code', 'ean_13']; } async detect(video) { "
                         "self.scanFrames = (self.scanFrames || 0) + 1; "
                         "return video.videoWidth && self.scanFrames > 3 ? [{format: 'qr_code', "
                         f"rawValue: {json.dumps(qr)}}}] : []; }} }};")
    page.reload()
    page.evaluate("window.hdmapCollect.ready")
    page.locator("#key-scan").wait_for(state="visible")
    assert "no key yet" in page.locator("#key-state").inner_text()
    page.click("#key-scan")
    page.wait_for_function("() => localStorage.getItem('hdmap.collect.key') !== null")
    assert page.evaluate("localStorage.getItem('hdmap.collect.key')") == key
    assert "key saved" in page.locator("#key-state").inner_text()
    assert page.locator("#status").inner_text() == "Device key scanned."
    assert page.locator("#scan-video").is_hidden()  # the camera is let go
    assert page.evaluate("document.getElementById('scan-video').srcObject") is None
    assert page.locator("#key-scan").inner_text() == "Scan key"
    assert not phone.log.errors, phone.log.errors


def test_served_files_and_headers(served: Stack) -> None:
    import hdmap.collect

    r = httpx.get(served.url + "/collect", timeout=10)
    assert r.status_code == 200 and "script-src 'self'" in r.headers["content-security-policy"]
    assert "<script>" not in r.text  # nothing inline
    for name in ("tus/tus.min.js", "fflate/fflate.min.js", "tus/LICENSE", "fflate/LICENSE",
                 "tus/THIRD-PARTY-NOTICES"):
        got = httpx.get(f"{served.url}/collect/static/{name}", timeout=10)
        assert got.status_code == 200
        assert got.content == (Path(hdmap.collect.__file__).parent / "static" / name
                               ).read_bytes()
    sw = httpx.get(served.url + "/collect/sw.js", timeout=10)
    assert sw.headers["service-worker-allowed"] == "/collect" and "/collect/static/" in sw.text
    man = httpx.get(served.url + "/collect/manifest.webmanifest", timeout=10).json()
    assert man["start_url"] == "/collect" and man["display"] == "standalone"
    missing = httpx.get(served.url + "/collect/static/../__init__.py", timeout=10)
    assert missing.status_code == 404


def test_https_from_another_host_and_the_warning_without_it(
        chromium: Any, tmp_path: Path) -> None:
    """A phone on the network reaches the server by name: over plain HTTP the page is not a
    secure context (no camera, no sensors) and says so; ``hdmap serve --ssl-keyfile
    --ssl-certfile`` makes it one. Chromium maps the name to 127.0.0.1."""
    key, cert = tmp_path / "key.pem", tmp_path / "cert.pem"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1",
                    "-subj", f"/CN={LAN_NAME}", "-keyout", str(key), "-out", str(cert)],
                   check=True, capture_output=True, timeout=60)
    port = free_port()
    https = f"https://127.0.0.1:{port}"
    env = {k: v for k, v in os.environ.items() if not k.startswith("HDMAP_")}
    env["HDMAP_LOG_LEVEL"] = "warning"
    proc = subprocess.Popen([sys.executable, "-m", "hdmap", "serve", "--host", "127.0.0.1",
                             "--port", str(port), "--workers", "0", "--data-dir",
                             str(tmp_path / "data"), "--ssl-keyfile", str(key),
                             "--ssl-certfile", str(cert)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    secure = chromium.new_context(ignore_https_errors=True)  # the self-signed certificate
    insecure = chromium.new_context()
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                if httpx.get(https + "/healthz", verify=False, timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                assert time.monotonic() < deadline and proc.poll() is None, "no HTTPS server"
                time.sleep(0.3)
        page = secure.new_page()
        page.goto(f"https://{LAN_NAME}:{port}/collect")
        page.evaluate("window.hdmapCollect.ready")
        assert page.evaluate("isSecureContext && !!navigator.mediaDevices")
        assert page.locator("#start").is_enabled()

        # the same page from http://LAN_NAME (the files relayed from the HTTPS server)
        def relay(route: Any) -> None:
            path = route.request.url.split(LAN_NAME, 1)[1]
            got = httpx.get(https + path, verify=False, timeout=10)
            route.fulfill(status=got.status_code, body=got.content,
                          content_type=got.headers.get("content-type", "text/plain"))

        plain = insecure.new_page()
        plain.route(f"http://{LAN_NAME}/**", relay)
        plain.goto(f"http://{LAN_NAME}/collect")
        plain.evaluate("window.hdmapCollect.ready")
        assert plain.evaluate("isSecureContext") is False
        assert "needs HTTPS" in plain.locator("#status").inner_text()
        assert plain.locator("#start").is_disabled()
    finally:
        secure.close()
        insecure.close()
        proc.terminate()
        proc.wait(timeout=20)


def test_deviceorientationabsolute_and_a_tab_closed_while_recording(
        served: Stack, chromium: Any, tmp_path: Path) -> None:
    """A browser without AbsoluteOrientationSensor and Accelerometer (hidden before the page
    runs): the page falls back to the deviceorientationabsolute event, driven by the same
    absolute-orientation override. The tab is reloaded while recording: the page packs what
    IndexedDB holds (with no key the bundle waits on the phone)."""
    with open_phone(chromium, served.url) as phone:
        page, cdp = phone.page, phone.cdp
        page.add_init_script("delete self.AbsoluteOrientationSensor; delete self.Accelerometer;")
        drive = Drive()
        drive.step(cdp)
        page.goto("/collect")
        page.evaluate("window.hdmapCollect.ready")
        page.click("#start")
        page.wait_for_function("() => window.hdmapCollect.recording() !== null")
        drive.run(page, cdp, 4.0)
        assert page.locator("#orientation-source").inner_text() == "deviceorientationabsolute"
        live = page.evaluate("window.hdmapCollect.recording()")
        t_cut = time.time()
        page.reload()  # the tab goes away mid-recording, no Stop
        page.evaluate("window.hdmapCollect.ready")
        page.wait_for_selector('li[data-state="zipped"] button.save-zip', timeout=30_000)
        assert page.evaluate("window.hdmapCollect.recording()") is None
        sid = sessions(page)[0]["id"]
        assert sid == live["id"]
        b64 = page.evaluate("id => window.hdmapCollect.zipBase64(id)", sid)

        # the key from a link (a QR code of /collect#key=KEY opened by the camera app): kept
        # as a pasted one, gone from the address at once, and the waiting bundle uploads
        key = served.key("device", "phone-1")
        page.goto("about:blank")
        page.goto(f"/collect#key={key}")
        page.evaluate("window.hdmapCollect.ready")
        assert page.evaluate("location.hash") == "" and "key" not in page.url, page.url
        assert page.url.endswith("/collect")
        assert page.evaluate("localStorage.getItem('hdmap.collect.key')") == key
        assert "key saved" in page.locator("#key-state").inner_text()
        # uploaded with that key: the API made a job
        wait_for("the upload", lambda: sessions(page)[0]["job_id"], 60, page)
        assert not any(key in r for r in phone.log.requests)  # the fragment stays on the phone
        wait_for("the job to end", lambda: sessions(page)[0]["job_state"] in (
            "succeeded", "failed", "cancelled"), 180, page)
    import base64

    path = tmp_path / "bundle.zip"
    path.write_bytes(base64.b64decode(b64))
    from hdmap.bundle.validate import validate

    report, _ = validate(path)
    assert report.ok, [str(p) for p in report.problems]
    with zipfile.ZipFile(path) as z:
        manifest = json.loads(z.read("manifest.json"))
        orient = read_csv(z, "orientation.csv")
        gnss = read_csv(z, "gnss.csv")
        frames = read_csv(z, "frames.csv")
    assert manifest["browser"]["orientation_source"] == "deviceorientationabsolute"
    # at most the last second (one flush) is lost with the tab
    assert len(frames) >= live["frames"] - 2 and len(gnss) >= live["fixes"] - 4 > 0
    assert int(gnss[-1]["t_ns"]) / 1e9 > t_cut - 1.5
    inj = Rotation.from_quat([s["q_xyzw"] for s in drive.sent])
    got = np.array([[float(r[k]) for k in ("qx", "qy", "qz", "qw")] for r in orient])
    assert len(got) >= 5
    for q in Rotation.from_quat(got):
        # the event's angles come rounded to 0.1 degree
        assert np.degrees((inj * q.inv()).magnitude()).min() < 0.3


def test_what_the_server_would_refuse_is_held_and_a_fixed_key_uploads(
        served: Stack, chromium: Any, artifacts: Path) -> None:
    """The page tells the truth before uploading (issue 28, item 5): a recording without an
    absolute heading or a GNSS fix is held on the phone with what is wrong and what to do
    (codes.json's texts, the server's codes) and sent only on "upload anyway"; a key is
    checked with the server when it is saved (a refused one is not kept); a recording
    refused for its key (revoked meanwhile) uploads once a working key is saved, and its
    finished job links to the viewer at that session."""
    from hdmap.collect import problem_texts

    texts = problem_texts()
    with open_phone(chromium, served.url) as phone:
        page = phone.page
        # no AbsoluteOrientationSensor, only relative orientation readings (Firefox's kind:
        # deviceorientation without north) and no location override: the page falls back to
        # relative orientation, records its rows, and gets no fix
        page.add_init_script("delete self.AbsoluteOrientationSensor;")
        phone.cdp.send("Emulation.setSensorOverrideEnabled",
                       {"enabled": True, "type": "relative-orientation"})
        phone.cdp.send("Emulation.setSensorOverrideReadings", {
            "type": "relative-orientation",
            "reading": {"quaternion": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}})
        page.goto("/collect")
        page.evaluate("window.hdmapCollect.ready")
        page.fill("#key", "hdm_nobody_knows_this")
        page.click("#key-save")
        page.wait_for_function("() => document.getElementById('key-state').dataset.code")
        state = page.locator("#key-state")
        assert state.get_attribute("data-code") == "auth.invalid_key"
        assert "Key not saved." in state.inner_text()
        assert texts["auth.invalid_key"]["fix"] in state.inner_text()
        assert page.evaluate("localStorage.getItem('hdmap.collect.key')") is None
        key = served.key("device", "phone-3")
        page.fill("#key", key)
        page.click("#key-save")
        page.wait_for_function("() => document.getElementById('key-state').textContent"
                               ".includes('accepted by the server')")
        page.click("#start")
        page.wait_for_function("() => window.hdmapCollect.recording() !== null")
        page.wait_for_timeout(3000)
        assert page.evaluate("window.hdmapCollect.recording().orientation") == \
            "deviceorientation-relative"
        page.click("#stop")
        page.wait_for_selector('li[data-state="held"]', timeout=30_000)
        held = page.locator('li[data-state="held"]')
        for code in ("browser.orientation_not_absolute", "gnss.empty"):
            p = held.locator(f'.problems p[data-code="{code}"]')
            assert p.inner_text() == texts[code]["message"] + " " + texts[code]["fix"]
        assert "Not uploaded" in page.locator("#status").inner_text()
        page.screenshot(path=str(artifacts / "collect-held.png"))
        page.wait_for_timeout(1000)
        assert not any("/v1/uploads" in r for r in phone.log.requests), phone.log.requests
        held.locator("button.upload-anyway").click()  # the person's choice: sent, refused
        wait_for("the upload anyway", lambda: any(
            r.startswith("POST") and "/v1/uploads" in r for r in phone.log.requests), 30, page)

    with open_phone(chromium, served.url) as phone:
        page, cdp = phone.page, phone.cdp
        drive = Drive()
        drive.step(cdp)
        page.goto("/collect")
        page.evaluate("window.hdmapCollect.ready")
        old = served.key("device", "phone-4")
        page.fill("#key", old)
        page.click("#key-save")
        page.wait_for_function("() => document.getElementById('key-state').textContent"
                               ".includes('accepted by the server')")
        who = httpx.get(served.url + "/viewer/whoami",
                        headers={"Authorization": f"Bearer {old}"}).json()
        with served.client("admin") as c:
            assert c.delete(f"/keys/{who['key_id']}").status_code == 204
        page.click("#start")
        page.wait_for_function("() => window.hdmapCollect.recording() !== null")
        drive.run(page, cdp, 8.0)
        page.click("#stop")
        page.wait_for_selector('li[data-state="needs_key"]', timeout=60_000)
        li = page.locator('li[data-state="needs_key"]')
        assert li.locator('.problems p[data-code="auth.invalid_key"]').inner_text() == (
            texts["auth.invalid_key"]["message"] + " " + texts["auth.invalid_key"]["fix"])
        sid = sessions(page)[0]["id"]
        new = served.key("device", "phone-5")
        page.fill("#key", new)
        page.click("#key-save")
        wait_for("the upload with the new key", lambda: sessions(page)[0]["job_id"], 60, page)
        wait_for("the job to end", lambda: sessions(page)[0]["job_state"] in (
            "succeeded", "failed", "cancelled"), 240, page)
        assert sessions(page)[0]["job_state"] == "succeeded"
        link = page.locator(f'li[data-session="{sid}"] a.viewer-link')
        link.wait_for(state="visible")
        assert link.get_attribute("href") == f"/viewer?session={sid}"
        page.screenshot(path=str(artifacts / "collect-key-fixed.png"))
