"""Open anything a user may hand us -- a bundle directory or zip, a bare GnssLogger log, a
bare Sensor Logger export -- into one :class:`Session`."""

from __future__ import annotations

import codecs
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hdmap.bundle import gnsslogger, sensorlogger
from hdmap.bundle.fs import BundleFS, Limits, is_zip, open_fs, regular_or_dir
from hdmap.bundle.images import FRAMES_FILE, VIDEO_FILE, read_frames
from hdmap.bundle.jsonparts import intrinsics_from_json, parse_json
from hdmap.bundle.model import Session
from hdmap.bundle.native import STREAM_FILES, read_native_streams
from hdmap.bundle.textcheck import checked_text, clean_problems, quoted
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
    zip, no manifest); :func:`hdmap.bundle.validate.validate` adds the content checks. Every
    problem's text is escaped and bounded (:func:`hdmap.bundle.textcheck.clean_problem`).
    """
    options = options or ReadOptions()
    try:
        session = _load(Path(path), options)
    except BundleError as exc:
        raise BundleError(clean_problems(exc.problems)) from exc
    session.problems = clean_problems(session.problems)
    return session


def _load(p: Path, options: ReadOptions) -> Session:
    if not p.exists() and not p.is_symlink():
        raise BundleError(Problem("bundle.not_found", "no such file or directory", file=str(p),
                                  hint="check the path"))
    regular_or_dir(p)  # a FIFO or a device would block: refused before anything is opened
    if p.is_file() and not is_zip(p):
        return _bare_log(p, options.limits)
    fs = open_fs(p, options.limits)
    if not fs.exists(MANIFEST):
        if sensorlogger.is_sensorlogger(fs):
            session = Session(source="sensorlogger", path=str(p))
            sensorlogger.parse(fs, "", session)
            for stream, file, what in (
                    (session.gnss, sensorlogger.LOCATION, "the GNSS stream"),
                    (session.attitude, sensorlogger.ORIENTATION,
                     "the orientation stream: no frame or detection can be placed")):
                if stream is None and not fs.exists(file):
                    session.problems.append(Problem(
                        "bundle.missing_file", f"no {file} ({what})", file=file,
                        hint=f"turn on {file.removesuffix('.csv')} in Sensor Logger and "
                             "export again"))
            return session
        raise BundleError(Problem("bundle.missing_file", f"no {MANIFEST}", file=MANIFEST,
                                  hint="see docs/bundle-format.md; every bundle starts with it"))
    return _native_bundle(fs, str(p))


def _bare_log(p: Path, limits: Limits) -> Session:
    """A bare GnssLogger ``.txt`` (anything else that is a single file is not a bundle)."""
    size = p.stat().st_size
    with p.open("rb") as f:
        head = f.read(4096)
    utf16 = any(gnsslogger.looks_like_gnsslogger(head.decode(enc, errors="replace").encode())
                for enc in ("utf-16-le", "utf-16-be"))
    if head.startswith((codecs.BOM_UTF16_LE, codecs.BOM_UTF16_BE)) or utf16:
        checked_text(head, p.name)  # raises bundle.bad_encoding: a UTF-16 log
    if not gnsslogger.looks_like_gnsslogger(head):
        if not head:
            raise BundleError(Problem("bundle.empty_file", "file is empty (0 bytes)",
                                      file=str(p), hint="pass a recording, not an empty file"))
        raise BundleError(Problem(
            "bundle.not_a_bundle", "not a bundle, a zip or a GnssLogger log", file=str(p),
            hint="pass a bundle directory or zip, a GnssLogger .txt or a Sensor Logger "
                 "export folder"))
    if size > limits.max_log_bytes:
        raise BundleError(Problem(
            "bundle.file_too_large", f"log is {size} bytes, over the limit of "
            f"{limits.max_log_bytes}", file=str(p), hint="split the log into shorter ones"))
    session = Session(source="gnsslogger", path=str(p))
    try:
        gnsslogger.parse(p.read_bytes(), p.name, session)
    except BundleError as exc:
        session.problems.extend(exc.problems)
        return session
    except OSError as exc:
        session.problems.append(Problem("bundle.unreadable", f"cannot read the log "
                                        f"({quoted(exc.strerror)})", file=p.name,
                                        hint="check the file's permissions"))
        return session
    if session.gnss is None:
        session.problems.append(Problem(
            "bundle.missing_file", "the log has no Fix rows (the GNSS stream)", file=p.name,
            hint="turn on location logging in GnssLogger and record again"))
    return session


def _guard(session: Session, fn: Any, *args: Any) -> Any:
    try:
        return fn(*args)
    except BundleError as exc:
        session.problems.extend(exc.problems)
        return None


def _native_bundle(fs: BundleFS, path: str) -> Session:
    manifest = parse_json(fs.read_text(MANIFEST), MANIFEST, "manifest")
    sensors: dict[str, Any] = manifest["sensors"]
    session = Session(source=sensors["format"], path=path, manifest=manifest)
    if fs.exists(INTRINSICS):
        doc = _guard(session, lambda: parse_json(fs.read_text(INTRINSICS), INTRINSICS,
                                                 "intrinsics"))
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
            _guard(session, lambda: gnsslogger.parse(
                fs.read_text(log, fs.limits.max_log_bytes), log, session))
        else:
            session.problems.append(Problem("bundle.missing_file", f"no GnssLogger log "
                                            f"{quoted(log)}",
                                            file=log, hint="add the log or fix sensors.path"))
    else:
        prefix = sensors.get("path", "").strip("/")
        sensor_prefix = prefix + "/" if prefix else ""
        sensorlogger.parse(fs, sensor_prefix, session)
    frames = _guard(session, read_frames, fs, manifest, sensor_prefix)
    if frames is not None:
        session.frames = frames
        known |= set(frames.files or ())
        if sensor_prefix is not None and frames.video not in (None, VIDEO_FILE):
            session.problems.append(sensorlogger.video_timing_warning(str(frames.video)))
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
