"""Real recordings end to end (issue #27 item 3): folders of geotagged phone photos through
``hdmap import`` and the perception stage with the bundled ONNX models, checked where no
surveyed map exists:

* **positions**: each keyframe's camera position (the pipeline's poses) against the photo's
  own EXIF GNSS position, against the accuracy the photo states (``h_acc_m``);
* **heading**: the camera heading the pipeline uses against the track's direction of travel
  (from the EXIF positions), and the raw EXIF / Mapillary compass against the same;
* **height**: each located detection's height above the road (``pipeline.gates.measure``,
  camera 1.4 m above it) against its class's range (``DEFAULT_CLASS_LIMITS``);
* **two recordings**: detections of the same class in two recordings of the same street,
  the distance from each in A to the nearest in B (median over those within 15 m).

Also gpmf-parser's real GoPro MAX clip (``scripts/fetch_real_samples.sh``) where present:
its GPS5 fixes are the reference (no compass). One picture per recording (track, view
cones, located detections) goes to ``docs/img/``.

The sample (tests/data/real_drive/, README there): OpenSfM's Lund walk (29 photos, iPhone
4S, 2014). There is ONE walk of that street, so the "two recordings" are a split of it into
two disjoint subsets (odd and even photos), not two visits. ``--berlin DIR`` adds OpenSfM's
three Berlin photos (``../shared/data/real/phone-photos``) as one more recording.

Usage: python scripts/bench_real_drive.py [--photos DIR] [--berlin DIR] [--gopro MP4]
                                          [--img-dir DIR] [--json]
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from hdmap.bundle.importers import import_recording
from hdmap.bundle.importers.exif import read_photo
from hdmap.bundle.importers.photos import photo_files
from hdmap.bundle.importers.track import track_heading_deg
from hdmap.bundle.validate import read_session_warned
from hdmap.config import load_settings
from hdmap.geo.geodesy import enu_from_geodetic
from hdmap.geo.projection import locate, undistort_pixels
from hdmap.pipeline.gates import DEFAULT_CLASS_LIMITS, camera_height_m, measure
from hdmap.pipeline.run import PerceivedSession, perceive_session
from hdmap.service.context import AppContext

ROOT = Path(__file__).resolve().parent.parent
PHOTOS = ROOT / "tests" / "data" / "real_drive" / "lund"
GOPRO = ROOT / "tests" / "data" / "real_drive" / "gopro" / "max-heromode.mp4"
PAIR_CAP_M = 15.0  # two detections farther apart than this are not the same object


def angle_diff_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs((np.asarray(a) - np.asarray(b) + 180.0) % 360.0 - 180.0)


def camera_heading_deg(ned_from_camera: np.ndarray) -> np.ndarray:
    fwd = ned_from_camera[:, :, 2]
    return np.mod(np.degrees(np.arctan2(fwd[:, 1], fwd[:, 0])), 360.0)


def subset(photos: list[Path], out: Path) -> Path:
    out.mkdir(parents=True)
    for p in photos:
        shutil.copy2(p, out / p.name)
    return out


def perceive(ctx: AppContext, folder: Path, work: Path) -> tuple[Any, PerceivedSession, float]:
    bundle = work / f"{folder.name}-bundle"
    t0 = time.perf_counter()
    report = import_recording([folder], bundle)
    if not report.ok:
        raise SystemExit(f"{folder}: import failed: {report.problems}")
    session, warnings = read_session_warned(bundle, ctx.read_options)
    p = perceive_session(session, ctx.perception, ctx.pipeline_options, warnings=warnings)
    return session, p, time.perf_counter() - t0


def located(session: Any, p: PerceivedSession) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) llh of the usable detections and (N,) their height above the road (m)."""
    det = p.det
    if not len(det) or p.K is None:
        return np.empty((0, 3)), np.empty(0)
    k = session.intrinsics
    uv = undistort_pixels(det.centre_uv(), p.K, k.distortion_model, k.distortion)
    llh = locate(uv, det.depth_m, p.K, p.key_ned_from_camera[det.frame],
                 p.key_position_llh[det.frame])
    m = measure(det, llh, p.key_position_llh[det.frame], p.K, p.key_position_llh,
                camera_height_m(session))
    return llh, m.height_m


def reference(source: Path, session: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The recording's own GNSS (t_ns, llh, compass heading or NaN): a photo folder's EXIF
    read again photo by photo; a video's fixes as imported (tests/unit/test_real_drive.py
    checks them against exiftool's)."""
    if source.is_dir():
        metas = sorted((read_photo(f) for f in photo_files(source)), key=lambda m: m.t_ns or 0)
        return (np.array([m.t_ns for m in metas], dtype=np.int64),
                np.array([[m.lat_deg, m.lon_deg, m.height_msl_m or 0.0] for m in metas]),
                np.array([np.nan if m.heading_deg is None else m.heading_deg for m in metas]))
    g = session.gnss
    return (np.asarray(g.t_ns, np.int64), np.stack([g.lat_deg, g.lon_deg, g.height_m], 1),
            np.full(len(g), np.nan))


def figures(source: Path, session: Any, p: PerceivedSession, seconds: float) -> dict[str, Any]:
    ref_t, exif_llh, compass = reference(source, session)
    travel = track_heading_deg(exif_llh[:, 0], exif_llh[:, 1])
    origin = exif_llh[0]
    ref_enu = enu_from_geodetic(exif_llh, origin)
    at_key = np.stack([np.interp(p.key_t_ns, ref_t, ref_enu[:, k]) for k in (0, 1)], 1)
    idx = np.clip(np.searchsorted(ref_t, p.key_t_ns), 0, len(ref_t) - 1)
    d_m = np.hypot(*(enu_from_geodetic(p.key_position_llh, origin)[:, :2] - at_key).T)
    g = session.gnss
    h_acc = np.interp(p.key_t_ns, g.t_ns, g.h_acc_m)
    cam_dev = angle_diff_deg(camera_heading_deg(p.key_ned_from_camera), travel[idx])
    compass_dev = angle_diff_deg(compass, travel)
    kept = compass_dev[np.isfinite(compass_dev) & (compass_dev <= 90)]
    llh, height = located(session, p)
    cls = [str(c) for c in p.det.cls]
    lim = [DEFAULT_CLASS_LIMITS.get(c) for c in cls]
    inside = [lo <= h <= hi for h, (lo, hi) in
              zip(height, [x.height_m if x else (-np.inf, np.inf) for x in lim], strict=True)]
    return {
        "photos": len(ref_t), "keyframes": len(p.key_t_ns), "seconds": round(seconds, 1),
        "counts": p.counts,
        "position_vs_exif_m": {"median": float(np.median(d_m)), "max": float(np.max(d_m))},
        "stated_h_acc_m": {"median": float(np.median(h_acc)), "max": float(np.max(h_acc))},
        "within_stated": int((d_m <= h_acc).sum()),
        "camera_vs_travel_deg": {"median": float(np.median(cam_dev)),
                                 "p90": float(np.percentile(cam_dev, 90)),
                                 "max": float(np.max(cam_dev))},
        "compass_vs_travel_deg": ({"median": float(np.nanmedian(compass_dev)),
                                   "over_90": int((compass_dev > 90).sum()),
                                   "given": int(np.isfinite(compass_dev).sum()),
                                   "kept_median": float(np.median(kept)) if kept.size else None,
                                   "kept_max": float(np.max(kept)) if kept.size else None}
                                  if np.isfinite(compass_dev).any() else None),
        "detections": [{"cls": c, "lat": float(a[0]), "lon": float(a[1]),
                        "height_above_road_m": round(float(h), 2), "in_class_range": bool(ok),
                        "depth_m": round(float(z), 1), "keyframe": int(f)}
                       for c, a, h, ok, z, f in zip(cls, llh, height, inside, p.det.depth_m,
                                                    p.det.frame, strict=True)],
        "observations": [{"cls": o.cls, "lat": o.llh[0], "lon": o.llh[1]}
                         for o in p.observations],
        "_llh": llh, "_exif": exif_llh,
    }


def pair_distances(a: dict[str, Any], b: dict[str, Any], origin: np.ndarray) -> list[float]:
    """Each detection of A: the distance (m) to the nearest of the same class in B."""
    out = []
    ea = enu_from_geodetic(a["_llh"], origin)[:, :2] if len(a["_llh"]) else np.empty((0, 2))
    eb = enu_from_geodetic(b["_llh"], origin)[:, :2] if len(b["_llh"]) else np.empty((0, 2))
    cb = np.array([d["cls"] for d in b["detections"]])
    for i, d in enumerate(a["detections"]):
        same = np.flatnonzero(cb == d["cls"])
        if same.size:
            dist = float(np.min(np.hypot(*(eb[same] - ea[i]).T)))
            if dist <= PAIR_CAP_M:
                out.append(dist)
    return out


def draw(name: str, p: PerceivedSession, fig: dict[str, Any], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    origin = fig["_exif"][0]
    exif = enu_from_geodetic(fig["_exif"], origin)
    cam = enu_from_geodetic(p.key_position_llh, origin)
    ax = plt.figure(figsize=(6, 7)).gca()
    ax.plot(exif[:, 0], exif[:, 1], "o-", color="0.6", ms=3, lw=1, label="GNSS (EXIF / GPS5)")
    half = np.arctan(p.width / 2 / p.K[0, 0]) if p.K is not None else np.radians(30)
    for c, h in zip(cam, np.radians(camera_heading_deg(p.key_ned_from_camera)), strict=True):
        for s in (-half, half):
            ax.plot([c[0], c[0] + 12 * np.sin(h + s)], [c[1], c[1] + 12 * np.cos(h + s)],
                    color="tab:blue", lw=0.5, alpha=0.6)
    ax.plot(cam[:, 0], cam[:, 1], "^", color="tab:blue", ms=4, label="keyframe camera")
    if len(fig["_llh"]):
        obj = enu_from_geodetic(fig["_llh"], origin)
        classes = sorted({d["cls"] for d in fig["detections"]})
        for k, c in enumerate(classes):
            m = np.array([d["cls"] == c for d in fig["detections"]])
            ax.plot(obj[m, 0], obj[m, 1], "x", color=plt.get_cmap("tab10")(k + 1), ms=7,
                    label=f"{c} ({int(m.sum())})")
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title(f"{name}: {fig['photos']} fixes, {len(fig['detections'])} located "
                 "detections", fontsize=10)
    ax.legend(fontsize=7, loc="best")
    plt.tight_layout()
    plt.savefig(out, dpi=90)
    plt.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--photos", type=Path, default=PHOTOS)
    ap.add_argument("--berlin", type=Path, default=None)
    ap.add_argument("--gopro", type=Path, default=GOPRO,
                    help="a GoPro MP4 (default: the clip scripts/fetch_real_samples.sh gets, "
                         "where present)")
    ap.add_argument("--img-dir", type=Path, default=ROOT / "docs" / "img")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    ctx = AppContext(load_settings())
    files = photo_files(args.photos)
    results: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        runs = {"lund": args.photos,
                "lund-odd": subset(files[0::2], work / "lund-odd"),
                "lund-even": subset(files[1::2], work / "lund-even")}
        if args.berlin is not None:
            runs["berlin"] = args.berlin
        if args.gopro.is_file():
            runs["gopro-max"] = args.gopro
        for name, folder in runs.items():
            session, p, seconds = perceive(ctx, folder, work)
            results[name] = figures(folder, session, p, seconds)
            args.img_dir.mkdir(parents=True, exist_ok=True)
            draw(name, p, results[name], args.img_dir / f"real-{name}.png")
    origin = results["lund"]["_exif"][0]
    pairs = pair_distances(results["lund-odd"], results["lund-even"], origin)
    summary = {"two_recordings": "lund-odd vs lund-even (one walk split in two disjoint "
                                 "subsets of photos, not two visits)",
               "pairs": len(pairs), "of": len(results["lund-odd"]["detections"]),
               "median_m": float(np.median(pairs)) if pairs else None,
               "max_m": float(np.max(pairs)) if pairs else None}
    clean = {k: {kk: vv for kk, vv in v.items() if not kk.startswith("_")}
             for k, v in results.items()}
    if args.json:
        print(json.dumps({"recordings": clean, "same_street": summary}, indent=2))
        return
    for name, r in clean.items():
        print(f"== {name}: {r['photos']} fixes, {r['keyframes']} keyframes, "
              f"{len(r['detections'])} located detections, {len(r['observations'])} "
              f"session observations, {r['seconds']} s")
        print(f"  position vs the recording's GNSS: median "
              f"{r['position_vs_exif_m']['median']:.4f} m, max "
              f"{r['position_vs_exif_m']['max']:.4f} m; stated h_acc median "
              f"{r['stated_h_acc_m']['median']:.1f} m; within stated: {r['within_stated']}/"
              f"{r['keyframes']}")
        c = r["camera_vs_travel_deg"]
        print(f"  camera heading vs travel: median {c['median']:.1f}, p90 {c['p90']:.1f}, max "
              f"{c['max']:.1f} deg")
        if r["compass_vs_travel_deg"]:
            q = r["compass_vs_travel_deg"]
            print(f"  raw EXIF compass vs travel: median {q['median']:.1f} deg, "
                  f"{q['over_90']}/{q['given']} over 90 deg (replaced by the track's); the "
                  f"kept: median {q['kept_median']:.1f}, max {q['kept_max']:.1f} deg")
        ok = sum(d["in_class_range"] for d in r["detections"])
        print(f"  heights in class range: {ok}/{len(r['detections'])}; gate counts "
              f"{ {k: v for k, v in r['counts'].items() if k.startswith('gate')} }")
        for d in r["detections"]:
            print(f"    {d['cls']:<18} kf {d['keyframe']:>2} depth {d['depth_m']:>5} m "
                  f"height {d['height_above_road_m']:>5} m")
    print(f"== same street ({summary['two_recordings']}): {summary['pairs']} of "
          f"{summary['of']} detections have a same-class one within {PAIR_CAP_M:g} m; median "
          f"{summary['median_m'] or float('nan'):.2f} m, max "
          f"{summary['max_m'] or float('nan'):.2f} m")


if __name__ == "__main__":
    main()
