"""Browser bundles (the /collect page): the manifest's ``browser`` object, the warnings
``hdmap validate`` gives them, and the page's pure helpers (orientation.js, run under node)
checked against scipy's rotations."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import hdmap.collect
from hdmap.bundle.browser import browser_problems
from hdmap.bundle.validate import validate

EXAMPLE = Path(__file__).resolve().parents[1] / "data" / "example_bundle"
ORIENTATION_JS = Path(hdmap.collect.__file__).parent / "static" / "orientation.js"
BROWSER = {"user_agent": "Mozilla/5.0 (Linux; Android 14; Pixel 7) Chrome/131",
           "orientation_source": "AbsoluteOrientationSensor",
           "frame_timing": "requestVideoFrameCallback.captureTime",
           "accel_source": "Accelerometer", "intrinsics": "estimated_from_fov", "fov_deg": 66,
           "track_settings": {"width": 160, "height": 120, "frameRate": 30},
           "screen_orientation": "landscape-primary", "altitude_missing_rows": 0}


def browser_bundle(tmp_path: Path, **browser: Any) -> Path:
    out = tmp_path / "bundle"
    shutil.copytree(EXAMPLE, out)
    manifest = json.loads((out / "manifest.json").read_text())
    manifest["browser"] = {**BROWSER, **browser}
    (out / "manifest.json").write_text(json.dumps(manifest))
    return out


def codes(report: Any) -> dict[str, str]:
    return {p.code: p.severity for p in report.problems}


def test_a_browser_bundle_validates_with_its_warnings(tmp_path: Path) -> None:
    report, session = validate(browser_bundle(tmp_path))
    assert report.ok and session is not None
    assert codes(report) == {"browser.estimated_intrinsics": "warning",
                             "browser.orientation_reference": "warning"}


def test_each_shortcoming_has_its_code(tmp_path: Path) -> None:
    report, _ = validate(browser_bundle(tmp_path, frame_timing="requestVideoFrameCallback.now",
                                        frames_without_capture_time=3,
                                        orientation_source="webkitCompassHeading",
                                        altitude_missing_rows=7, intrinsics="calibrated"))
    found = codes(report)
    assert report.ok
    assert found == {"browser.orientation_reference": "warning",
                     "browser.frame_timing": "warning", "browser.no_altitude": "warning"}
    by_code = {p.code: p for p in report.problems}
    assert "iOS Safari" in by_code["browser.orientation_reference"].message
    assert "7 GNSS fixes" in by_code["browser.no_altitude"].message
    assert by_code["browser.frame_timing"].message.startswith("3 frame times")


def test_relative_orientation_is_refused(tmp_path: Path) -> None:
    report, _ = validate(browser_bundle(tmp_path,
                                        orientation_source="deviceorientation-relative"))
    assert not report.ok
    assert codes(report)["browser.orientation_not_absolute"] == "error"


def test_the_browser_object_is_checked_by_the_schema(tmp_path: Path) -> None:
    report, _ = validate(browser_bundle(tmp_path, orientation_source="a guess", extra=1))
    schema = [p for p in report.problems if p.code == "manifest.schema"]
    assert len(schema) == 2 and not report.ok


def test_other_bundles_get_no_browser_problems() -> None:
    manifest = json.loads((EXAMPLE / "manifest.json").read_text())
    assert browser_problems(manifest) == []


def run_js(expr: str) -> Any:
    """Evaluate ``expr`` with orientation.js loaded (its helpers as ``O``): under node, or in
    Debian's Chromium where node is missing (CI installs Chromium for tests/browser)."""
    node = shutil.which("node")
    if node is not None:
        script = (f"const O = require({json.dumps(str(ORIENTATION_JS))}).hdmapOrientation;\n"
                  f"process.stdout.write(JSON.stringify({expr}));")
        out = subprocess.run([node, "-e", script], capture_output=True, text=True, timeout=30,
                             check=True)
        return json.loads(out.stdout)
    chromium = Path("/usr/bin/chromium")
    sync_api = pytest.importorskip("playwright.sync_api")
    if not chromium.exists():
        pytest.skip("neither node nor Chromium is installed")
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(chromium), args=["--no-sandbox"])
        try:
            page = browser.new_page()
            page.add_script_tag(path=str(ORIENTATION_JS))
            return page.evaluate(f"() => {{ const O = self.hdmapOrientation; return {expr}; }}")
        finally:
            browser.close()


def test_euler_angles_become_enu_from_body_as_scipy_makes_it() -> None:
    rng = np.random.default_rng(18)
    angles = np.column_stack([rng.uniform(0, 360, 50), rng.uniform(-180, 180, 50),
                              rng.uniform(-90, 90, 50)])
    got = np.array(run_js(f"{json.dumps(angles.tolist())}.map(a => O.quatFromEuler(...a))"))
    # W3C DeviceOrientation: R = Rz(alpha) Rx(beta) Ry(gamma), intrinsic Z-X'-Y''
    want = Rotation.from_euler("ZXY", angles, degrees=True)
    got_r = Rotation.from_quat(got[:, [1, 2, 3, 0]])
    assert np.degrees((got_r * want.inv()).magnitude()).max() < 1e-9
    assert (got[:, 0] >= 0).all()  # one hemisphere
    assert np.allclose(np.linalg.norm(got, axis=1), 1.0)


def test_sensor_quaternion_compass_intrinsics_and_times() -> None:
    q = run_js("O.quatFromSensor([0.1, 0.2, 0.3, -0.9])")
    n = np.linalg.norm([0.1, 0.2, 0.3, 0.9])
    assert q == pytest.approx([0.9 / n, -0.1 / n, -0.2 / n, -0.3 / n])  # (w, x, y, z), w >= 0
    assert run_js("[0, 90, 359.5, 180].map(O.alphaFromCompass)") == [0, 270, 0.5, 180]
    k = run_js("O.intrinsics(1280, 720, 66)")
    f = 640 / np.tan(np.radians(33))
    assert k["fx"] == pytest.approx(f, abs=5e-4) and k["fx"] == k["fy"]
    assert (k["cx"], k["cy"], k["width"], k["height"]) == (640, 360, 1280, 720)
    assert k["distortion"] == {"model": "none", "coefficients": []}
    assert run_js("O.nsFromMs(1797109585900.6)") == "1797109585900600000"
    assert run_js("O.nsFromMs(1780000000000)") == "1780000000000000000"
    assert run_js("[0, 90, 270, 180].map(O.mountFromScreenAngle)") == [
        "portrait", "landscape_top_left", "landscape_top_right", "portrait"]
