"""``hdmap import``: real recordings (geotagged photos, GoPro, CAMM, BlackVue, a video with a
GPX / NMEA track) -> bundle format v1.

:func:`import_recording` finds which importer a source needs, reads it into a
:class:`.recording.Recording` and writes it all or nothing (:func:`.emit.emit`). Every failure
is a :class:`hdmap.errors.BundleError` with an ``import.*`` code (docs/bundle-format.md,
"Imported recordings").
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from hdmap.bundle.importers.blackvue import import_blackvue, is_blackvue
from hdmap.bundle.importers.camm import import_camm
from hdmap.bundle.importers.emit import emit
from hdmap.bundle.importers.gopro import import_gopro
from hdmap.bundle.importers.mp4 import MP4_SUFFIXES, mp4_error, open_movie
from hdmap.bundle.importers.photos import import_photos as _import_photos
from hdmap.bundle.importers.photos import is_photo_folder, photo_files
from hdmap.bundle.importers.recording import Recording
from hdmap.bundle.importers.video_track import import_video_track, sidecar_track
from hdmap.bundle.open import ReadOptions
from hdmap.bundle.textcheck import quoted
from hdmap.bundle.validate import Report
from hdmap.errors import BundleError, Problem


@dataclass(frozen=True, slots=True)
class ImportOptions:
    fov_deg: float | None = None  # horizontal field of view when the source has no focal length
    track: Path | None = None  # a GPX / NMEA track for a video (else clip.gpx beside clip.mp4)
    clock_offset_s: float | None = None  # video start = mvhd creation time + this (UTC)
    refine_offset: bool = False  # refine the start by optical flow against the track's speed


#: telemetry sample entry -> source kind
TELEMETRY_ENTRIES = {"gpmd": "gopro", "camm": "camm"}


def track_for(sources: list[Path], opts: ImportOptions) -> Path | None:
    """The track file for a video: ``--track``, else one beside it with the same name."""
    if opts.track is not None:
        return opts.track
    return sidecar_track(sources[0]) if len(sources) == 1 else None


def detect(sources: list[Path], opts: ImportOptions | None = None) -> str:
    """The kind of recording ``sources`` make (``photos``, ``gopro``, ``camm``, ``blackvue``,
    ``video_track``), or :class:`BundleError`. An MP4's kind is its telemetry track's (only
    ``moov`` is read), else BlackVue's GPS log, else a track file given or beside it; a track
    given with ``--track`` always makes ``video_track``."""
    opts = opts or ImportOptions()
    if opts.track is not None and not opts.track.is_file():
        raise BundleError(Problem("import.track_unreadable", "no such track file",
                                  file=str(opts.track), hint="check the path given with --track"))
    for p in sources:
        if not p.exists():
            raise BundleError(Problem("bundle.not_found", "no such file or directory",
                                      file=str(p), hint="check the path"))
    if len(sources) == 1 and is_photo_folder(sources[0]):
        return "photos"
    if len(sources) == 1 and sources[0].is_file() and sources[0].suffix.lower() in MP4_SUFFIXES:
        movie = open_movie(sources[0])
        if opts.track is not None:
            return "video_track"
        for t in movie.tracks:
            if t.entry in TELEMETRY_ENTRIES:
                return TELEMETRY_ENTRIES[t.entry]
        if is_blackvue(movie):
            return "blackvue"
        if track_for(sources, opts) is not None:
            return "video_track"
        raise mp4_error("no_telemetry", "the video has no telemetry track hdmap reads "
                        f"(tracks: {', '.join(t.entry or t.handler for t in movie.tracks)}) "
                        "and no track file beside it", sources[0],
                        "pass the video's GPX or NMEA track with --track (or put clip.gpx "
                        "beside clip.mp4); hdmap reads GoPro, CAMM and BlackVue MP4s by "
                        "themselves")
    names = ", ".join(quoted(p.name) for p in sources[:5])
    raise BundleError(Problem(
        "import.unknown_source", f"not a recording hdmap import reads: {names}",
        file=str(sources[0]), hint="pass a folder of geotagged JPEG photos, a GoPro, CAMM or "
                                   "BlackVue MP4, or a video with --track clip.gpx (see "
                                   "docs/bundle-format.md, 'Imported recordings')"))


def work_items(kind: str, sources: list[Path]) -> int:
    """How many steps reading ``sources`` takes (for a progress bar)."""
    return len(photo_files(sources[0])) if kind == "photos" else 1


def read_recording(kind: str, sources: list[Path], opts: ImportOptions,
                   progress: Callable[[int], None] | None = None) -> Recording:
    if kind == "photos":
        return _import_photos(sources[0], opts.fov_deg, progress)
    if kind == "gopro":
        return import_gopro(open_movie(sources[0]), opts.fov_deg)
    if kind == "camm":
        return import_camm(open_movie(sources[0]), opts.fov_deg)
    if kind == "blackvue":
        return import_blackvue(open_movie(sources[0]), opts.fov_deg)
    track = track_for(sources, opts)
    if kind == "video_track" and track is not None:
        return import_video_track(open_movie(sources[0]), track, opts.clock_offset_s,
                                  opts.fov_deg, opts.refine_offset)
    raise BundleError(Problem("import.unknown_source", f"no importer for {kind}",
                              file=str(sources[0])))


def import_recording(sources: list[Path], out: Path, opts: ImportOptions | None = None,
                     read_options: ReadOptions | None = None,
                     progress: Callable[[int], None] | None = None) -> Report:
    """Convert ``sources`` into the bundle folder ``out``; returns its validation report."""
    opts = opts or ImportOptions()
    kind = detect(sources, opts)
    rec = read_recording(kind, sources, opts, progress)
    return emit(rec, out, read_options)


def is_bundle(path: Path) -> bool:
    """A bundle as hdmap reads it: a folder with ``manifest.json``, or a ``.zip``."""
    return (path.is_dir() and (path / "manifest.json").is_file()) or (
        path.is_file() and path.suffix.lower() == ".zip")


def is_recording(path: Path) -> bool:
    """What ``hdmap import`` converts (not a bundle): a folder of geotagged photos, or an
    MP4 / MOV (its telemetry, a BlackVue GPS log or a track file beside it decides which
    importer; one with none of these is ``import.no_telemetry``)."""
    if is_bundle(path) or not path.exists():
        return False
    return is_photo_folder(path) or (path.is_file() and path.suffix.lower() in MP4_SUFFIXES)


def as_bundles(paths: list[Path], workdir: Path, opts: ImportOptions | None = None,
               read_options: ReadOptions | None = None) -> list[tuple[Path, Path]]:
    """Each of ``paths`` as a bundle: a bundle as it is, any other recording (a photo
    folder, a GoPro, CAMM or BlackVue MP4, a video with clip.gpx beside it) converted into
    ``workdir`` first (``hdmap process`` and
    ``hdmap upload`` take recordings directly). Returns (given path, bundle path) pairs; a
    recording that cannot be converted raises its ``import.*`` :class:`BundleError`."""
    out: list[tuple[Path, Path]] = []
    for k, p in enumerate(paths):
        if not is_recording(p):  # a bundle, a GnssLogger log, a missing path: the reader's
            out.append((p, p))
            continue
        target = workdir / f"{k:03d}-{p.stem or 'recording'}"
        import_recording([p], target, opts, read_options)
        out.append((p, target))
    return out


__all__ = ["ImportOptions", "as_bundles", "detect", "import_recording", "is_bundle",
           "is_recording", "read_recording", "work_items"]
