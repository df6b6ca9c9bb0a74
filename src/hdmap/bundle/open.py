"""Open anything a user may hand us -- a bundle directory or zip, a bare GnssLogger log, a
bare Sensor Logger export -- into one :class:`Session`."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hdmap.bundle import gnsslogger, sensorlogger
from hdmap.bundle.fs import BundleFS, Limits, open_fs
from hdmap.bundle.images import FRAMES_FILE, VIDEO_FILE, read_frames
from hdmap.bundle.jsonparts import intrinsics_from_json, parse_json
from hdmap.bundle.model import Session
from hdmap.bundle.native import STREAM_FILES, read_native_streams
from hdmap.errors import BundleError, Problem

MANIFEST = "manifest.json"
INTRINSICS = "intrinsics.json"


@dataclass(frozen=True, slots=True)
class ReadOptions:
    """How to read and judge a session. Defaults match :class:`hdmap.config.Settings`."""

    gnss_provider_preference: tuple[str, ...] = ("GPS", "FLP", "NLP")
    max_gnss_gap_s: float = 2.0
    limits: Limits = field(default_factory=Limits)
    check_images: bool = True


def load_session(path: str | Path, options: ReadOptions | None = None) -> Session:
    """Read ``path`` into a :class:`Session`, collecting every problem in ``session.problems``.

    Raises :class:`BundleError` only when nothing can be read at all (missing path, unsafe
    zip, no manifest); :func:`hdmap.bundle.validate.validate` adds the content checks.
    """
    options = options or ReadOptions()
    p = Path(path)
    if not p.exists():
        raise BundleError(Problem("bundle.not_found", "no such file or directory", file=str(p),
                                  hint="check the path"))
    if p.is_file() and not _is_zip(p):
        head = p.open("rb").read(4096)
        if not gnsslogger.looks_like_gnsslogger(head):
            raise BundleError(Problem(
                "bundle.not_a_bundle", "not a bundle, a zip or a GnssLogger log", file=str(p),
                hint="pass a bundle directory or zip, a GnssLogger .txt or a Sensor Logger "
                     "export folder"))
        session = Session(source="gnsslogger", path=str(p))
        try:
            gnsslogger.parse(p.read_bytes(), p.name, session)
        except BundleError as exc:
            session.problems.extend(exc.problems)
        return session
    fs = open_fs(p, options.limits)
    if not fs.exists(MANIFEST):
        if sensorlogger.is_sensorlogger(fs):
            session = Session(source="sensorlogger", path=str(p))
            sensorlogger.parse(fs, "", session)
            return session
        raise BundleError(Problem("bundle.missing_file", f"no {MANIFEST}", file=MANIFEST,
                                  hint="see docs/bundle-format.md; every bundle starts with it"))
    return _native_bundle(fs, str(p))


def _is_zip(p: Path) -> bool:
    import zipfile

    return p.suffix.lower() == ".zip" or zipfile.is_zipfile(p)


def _guard(session: Session, fn: Any, *args: Any) -> Any:
    try:
        return fn(*args)
    except BundleError as exc:
        session.problems.extend(exc.problems)
        return None


def _native_bundle(fs: BundleFS, path: str) -> Session:
    manifest = parse_json(fs.read_bytes(MANIFEST), MANIFEST, "manifest")
    sensors: dict[str, Any] = manifest["sensors"]
    session = Session(source=sensors["format"], path=path, manifest=manifest)
    if fs.exists(INTRINSICS):
        doc = _guard(session, parse_json, fs.read_bytes(INTRINSICS), INTRINSICS, "intrinsics")
        if doc is not None:
            session.intrinsics = intrinsics_from_json(doc)
    else:
        session.problems.append(Problem("bundle.missing_file", f"no {INTRINSICS}",
                                        file=INTRINSICS, hint="write the camera intrinsics"))
    known = {MANIFEST, INTRINSICS, FRAMES_FILE, VIDEO_FILE}
    sensor_prefix: str | None = None
    fmt = sensors["format"]
    if fmt == "native":
        read_native_streams(fs, manifest, session)
        known |= STREAM_FILES
    elif fmt == "gnsslogger":
        log = sensors.get("path", "gnss_log.txt")
        known.add(log)
        if fs.exists(log):
            _guard(session, gnsslogger.parse, fs.read_bytes(log), log, session)
        else:
            session.problems.append(Problem("bundle.missing_file", f"no GnssLogger log {log!r}",
                                            file=log, hint="add the log or fix sensors.path"))
    else:
        prefix = sensors.get("path", "").strip("/")
        sensor_prefix = prefix + "/" if prefix else ""
        sensorlogger.parse(fs, sensor_prefix, session)
    frames = _guard(session, read_frames, fs, manifest, sensor_prefix)
    if frames is not None:
        session.frames = frames
        known |= set(frames.files or ())
    for name, stream in (("gnss", session.gnss), ("orientation", session.attitude)):
        if stream is None and not any(p.file and name in p.file for p in session.problems):
            file = {"native": f"{name}.csv"}.get(fmt, sensors.get("path", fmt))
            session.problems.append(Problem(
                "bundle.missing_file", f"no {name} stream", file=str(file),
                hint=f"every bundle needs {name} rows; see docs/bundle-format.md"))
    for name in fs.names():
        if name in known or (sensor_prefix is not None and name.startswith(sensor_prefix)):
            continue
        session.problems.append(Problem(
            "bundle.unknown_file", "file is not part of bundle format v1", file=name,
            hint="remove it, or list it in frames.csv if it is a frame"))
    return session
