"""Read-only access to a bundle that is a directory or a ``.zip``, with the safety checks.

A zip is checked before anything in it is read: its entry count (from the end record, before
the central directory is parsed), entries escaping the bundle (``../``, absolute paths, drive
letters), symbolic links, duplicate names, encryption, compression methods we cannot read
(Deflate64, ...), total uncompressed size and compression ratio (zip bombs,
:mod:`hdmap.bundle.zipread`). Members are inflated as a stream, never past their declared
size nor past the bundle's inflation budget. A problem here stops
the read: nothing of an unsafe zip is extracted. A member that turns out damaged when read is
``zip.bad_member``.

A directory is listed without following links: a link that leads out of the bundle (or
nowhere) is ``bundle.unsafe_link``, a FIFO, socket or device inside it is
``bundle.not_regular_file`` (reading one could hang), and it may hold at most
``Limits.max_entries`` files.
"""

from __future__ import annotations

import lzma
import os
import stat
import struct
import tempfile
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

from hdmap.bundle.textcheck import MAX_LINE_BYTES, checked_text, quoted
from hdmap.bundle.zipread import InflateBudget, inflation_problems, iter_member, read_member
from hdmap.errors import BundleError, Problem

#: zip compression methods Python reads (stored, deflate, bzip2, lzma)
READABLE_COMPRESSION = frozenset({zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED, zipfile.ZIP_BZIP2,
                                  zipfile.ZIP_LZMA})
#: what a damaged archive or member can raise from the standard library
ZIP_ERRORS = (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError, struct.error,
              NotImplementedError, RuntimeError, UnicodeDecodeError, OverflowError, lzma.LZMAError)


@dataclass(frozen=True, slots=True)
class Limits:
    """Size limits for one bundle; a larger bundle is rejected before it is read."""

    max_bundle_bytes: int = 8 * 1024**3
    max_uncompressed_bytes: int = 16 * 1024**3
    max_zip_ratio: float = 200.0
    max_entries: int = 50_000  # files in a bundle (a 10-minute drive at 30 fps is 18,000)
    max_text_bytes: int = 128 * 1024**2  # one CSV (a 128 MB CSV adds ~400 MB at its peak)
    max_log_bytes: int = 64 * 1024**2  # one GnssLogger log (a 64 MB log adds ~370 MB)
    max_line_bytes: int = MAX_LINE_BYTES
    max_image_pixels: int = 50_000_000  # per frame, judged from the header before decoding


class BundleFS:
    """Names are POSIX paths relative to the bundle root."""

    root: str
    limits: Limits

    def names(self) -> list[str]:
        raise NotImplementedError

    def exists(self, name: str) -> bool:
        return name in self._name_set()

    def size(self, name: str) -> int:
        """Bytes of ``name`` (uncompressed)."""
        raise NotImplementedError

    def read_bytes(self, name: str) -> bytes:
        raise NotImplementedError

    def read_text(self, name: str, max_bytes: int | None = None) -> bytes:
        """``name``'s bytes once they pass :func:`checked_text` (size, encoding, lines);
        ``max_bytes`` defaults to ``limits.max_text_bytes``."""
        size = self.size(name)
        limit = self.limits.max_text_bytes if max_bytes is None else max_bytes
        if size > limit:
            raise BundleError(Problem(
                "bundle.file_too_large", f"file is {size} bytes, over the limit of "
                f"{limit} for one text file", file=name,
                hint="split the recording into shorter sessions"))
        return checked_text(self.read_bytes(name), name, self.limits.max_line_bytes)

    def local_path(self, name: str) -> Path:
        """A real file path for ``name`` (zip members are extracted to a temporary file)."""
        raise NotImplementedError

    def _name_set(self) -> set[str]:
        cached: set[str] | None = getattr(self, "_names_cache", None)
        if cached is None:
            cached = set(self.names())
            self._names_cache = cached
        return cached


def _too_many(root: str, limit: int) -> BundleError:
    return BundleError(Problem(
        "bundle.too_many_files", f"bundle holds more than {limit} files", file=root,
        hint="split the recording into shorter sessions, or store frames as a video"))


class DirFS(BundleFS):
    def __init__(self, root: Path, limits: Limits) -> None:
        self.root = str(root)
        self.limits = limits
        self._root = root
        self._sizes: dict[str, int] = {}
        problems: list[Problem] = []
        resolved_root = root.resolve()
        stack = [root]
        while stack:
            folder = stack.pop()
            try:
                entries = list(os.scandir(folder))
            except OSError as exc:
                raise BundleError(Problem(
                    "bundle.unreadable", f"cannot list a folder ({quoted(exc.strerror)})",
                    file=folder.relative_to(root).as_posix() or ".",
                    hint="check the bundle's permissions")) from exc
            for entry in entries:
                path = Path(entry.path)
                name = path.relative_to(root).as_posix()
                problem = self._entry(entry, path, name, resolved_root)
                if problem is not None:
                    problems.append(problem)
                elif entry.is_dir(follow_symlinks=False):
                    stack.append(path)
                if len(self._sizes) > limits.max_entries:
                    raise _too_many(self.root, limits.max_entries)
        if problems:
            raise BundleError(problems)
        self._names = sorted(self._sizes)
        total = sum(self._sizes.values())
        if total > limits.max_bundle_bytes:
            raise BundleError(Problem(
                "bundle.too_large", f"bundle holds {total} bytes, over the limit of "
                f"{limits.max_bundle_bytes}", file=self.root,
                hint="split the recording into shorter sessions or lower the frame rate"))

    def _entry(self, entry: os.DirEntry[str], path: Path, name: str,
               resolved_root: Path) -> Problem | None:
        """Record a regular file (links inside the bundle allowed); a problem otherwise."""
        try:
            st = entry.stat(follow_symlinks=False)
        except OSError as exc:
            return Problem("bundle.unreadable", f"cannot read the entry ({quoted(exc.strerror)})",
                           file=name, hint="check the bundle's permissions")
        if stat.S_ISDIR(st.st_mode):
            return None
        if stat.S_ISLNK(st.st_mode):
            try:
                target = path.resolve()
                inside = target.is_relative_to(resolved_root) and target.exists()
            except (OSError, RuntimeError):  # a loop of links
                inside = False
            if not inside:
                return Problem("bundle.unsafe_link", "a symbolic link that leads out of the "
                               "bundle (or nowhere)", file=name,
                               hint="copy the file into the bundle instead of linking to it")
            st = target.stat()
            if stat.S_ISDIR(st.st_mode):
                return Problem("bundle.unsafe_link", "a symbolic link to a folder", file=name,
                               hint="copy the folder into the bundle instead of linking to it")
        if not stat.S_ISREG(st.st_mode):
            return Problem("bundle.not_regular_file", "not a regular file (a FIFO, socket or "
                           "device)", file=name, hint="bundles hold regular files only")
        self._sizes[name] = st.st_size
        return None

    def names(self) -> list[str]:
        return list(self._names)

    def size(self, name: str) -> int:
        return self._sizes[name]

    def read_bytes(self, name: str) -> bytes:
        try:
            return (self._root / name).read_bytes()
        except OSError as exc:
            raise BundleError(Problem("bundle.unreadable", f"cannot read the file "
                                      f"({quoted(exc.strerror)})", file=name,
                                      hint="check the bundle's permissions")) from exc

    def local_path(self, name: str) -> Path:
        return self._root / name


def unsafe_name(name: str) -> bool:
    p = PurePosixPath(name.replace("\\", "/"))
    return name.startswith(("/", "\\")) or ".." in p.parts or (len(name) > 1 and name[1] == ":")


def zip_entry_count(path: Path) -> int | None:
    """The entry count the zip's end record declares (zip64 aware), or None if it has none.

    Read from the last 64 KiB, so a zip with a million entries is judged without parsing them.
    """
    with path.open("rb") as f:
        size = f.seek(0, os.SEEK_END)
        tail_len = min(size, 65_557)
        f.seek(size - tail_len)
        tail = f.read(tail_len)
        at = tail.rfind(b"PK\x05\x06")
        if at < 0 or at + 22 > len(tail):
            return None
        count: int = struct.unpack_from("<H", tail, at + 10)[0]
        if count != 0xFFFF or at < 20 or tail[at - 20:at - 16] != b"PK\x06\x07":
            return count
        (z64_offset,) = struct.unpack_from("<Q", tail, at - 20 + 8)
        if z64_offset + 56 > size:
            return None
        f.seek(z64_offset)
        rec = f.read(56)
        if rec[:4] != b"PK\x06\x06":
            return None
        return int(struct.unpack_from("<Q", rec, 32)[0])


class ZipFS(BundleFS):
    def __init__(self, path: Path, limits: Limits) -> None:
        self.root = str(path)
        self.limits = limits
        size = path.stat().st_size
        self._archive_bytes = size
        self._budget = InflateBudget(limits.max_uncompressed_bytes)
        if size > limits.max_bundle_bytes:
            raise BundleError(Problem(
                "bundle.too_large", f"zip is {size} bytes, over the limit of "
                f"{limits.max_bundle_bytes}", file=self.root,
                hint="split the recording into shorter sessions or lower the frame rate"))
        declared = zip_entry_count(path)
        if declared is not None and declared > limits.max_entries:
            raise BundleError(Problem(
                "zip.too_many_entries", f"archive declares {declared} entries, over the limit "
                f"of {limits.max_entries}", file=self.root,
                hint="split the recording into shorter sessions, or store frames as a video"))
        try:
            self._zip = zipfile.ZipFile(path)
        except ZIP_ERRORS as exc:
            raise BundleError(Problem(
                "zip.bad_zip", f"not a readable zip archive ({quoted(exc)})", file=self.root,
                hint="upload the bundle again; the archive is damaged or truncated")) from exc
        self._tmp: tempfile.TemporaryDirectory[str] | None = None
        problems = self._check(limits)
        if problems:
            self._zip.close()
            raise BundleError(problems)
        infos = [i for i in self._zip.infolist() if not i.is_dir()]
        prefix = _common_root([i.filename for i in infos])
        self._prefix = prefix
        self._infos = {i.filename[len(prefix):]: i for i in infos}
        self._names = sorted(self._infos)

    def _check(self, limits: Limits) -> list[Problem]:
        problems: list[Problem] = []
        infos = self._zip.infolist()
        if len(infos) > limits.max_entries:
            return [Problem("zip.too_many_entries", f"archive holds {len(infos)} entries, over "
                            f"the limit of {limits.max_entries}", file=self.root,
                            hint="split the recording into shorter sessions")]
        seen: set[str] = set()
        for info in infos:
            mode = info.external_attr >> 16
            shown_name = quoted(info.filename)
            if unsafe_name(info.filename):
                problems.append(Problem(
                    "zip.unsafe_path", f"entry {shown_name} points outside the bundle",
                    file=self.root, hint="zip the bundle with paths relative to its root"))
            if stat.S_ISLNK(mode):
                problems.append(Problem(
                    "zip.link", f"entry {shown_name} is a symbolic link", file=self.root,
                    hint="store files themselves, not links"))
            if info.filename in seen:
                problems.append(Problem(
                    "zip.duplicate_entry", f"entry {shown_name} appears more than once",
                    file=self.root, hint="zip each file of the bundle once"))
            seen.add(info.filename)
            if info.flag_bits & 0x1:
                problems.append(Problem(
                    "zip.encrypted", f"entry {shown_name} is encrypted", file=self.root,
                    hint="upload the bundle without a password"))
            elif info.compress_type not in READABLE_COMPRESSION:
                problems.append(Problem(
                    "zip.unsupported_compression", f"entry {shown_name} uses compression "
                    f"method {info.compress_type} (9 is Deflate64)", file=self.root,
                    hint="zip with the standard Deflate method (or store the files)"))
        problems += inflation_problems(infos, self._archive_bytes, limits.max_zip_ratio,
                                       limits.max_uncompressed_bytes, self.root)
        return problems

    def names(self) -> list[str]:
        return list(self._names)

    def size(self, name: str) -> int:
        return int(self._infos[name].file_size)

    def _bad_member(self, name: str, exc: BaseException) -> BundleError:
        return BundleError(Problem(
            "zip.bad_member", f"the archive member cannot be read ({quoted(exc)})", file=name,
            hint="upload the bundle again; the archive is damaged"))

    def read_bytes(self, name: str) -> bytes:
        try:
            return read_member(self._zip, self._infos[name], self._budget, name)
        except ZIP_ERRORS as exc:
            raise self._bad_member(name, exc) from exc

    def local_path(self, name: str) -> Path:
        if self._tmp is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="hdmap-zip-")
        out = Path(self._tmp.name) / name
        if not out.exists():
            out.parent.mkdir(parents=True, exist_ok=True)
            try:
                with out.open("wb") as dst:
                    for chunk in iter_member(self._zip, self._infos[name], self._budget, name):
                        dst.write(chunk)
            except BundleError:
                out.unlink(missing_ok=True)
                raise
            except ZIP_ERRORS as exc:
                out.unlink(missing_ok=True)
                raise self._bad_member(name, exc) from exc
        return out


def _common_root(names: list[str]) -> str:
    """A single top-level folder that every entry sits in (``bundle/...``), or ''."""
    if not names or not all("/" in n for n in names):
        return ""
    tops = {n.split("/", 1)[0] + "/" for n in names}
    if len(tops) != 1:
        return ""
    top = tops.pop()
    # a bundle zipped with its folder: keep the folder out of the names
    return top if any(n == top + "manifest.json" for n in names) else ""


def regular_or_dir(path: Path) -> None:
    """Raise ``bundle.not_regular_file`` unless ``path`` is a directory or a regular file
    (a FIFO or device would block or never end)."""
    try:
        st = path.stat()
    except OSError as exc:
        raise BundleError(Problem("bundle.not_found", f"cannot open the path "
                                  f"({quoted(exc.strerror)})", file=str(path),
                                  hint="check the path")) from exc
    if not (stat.S_ISDIR(st.st_mode) or stat.S_ISREG(st.st_mode)):
        raise BundleError(Problem(
            "bundle.not_regular_file", "not a regular file or directory (a FIFO, socket or "
            "device)", file=str(path), hint="pass a bundle directory, a .zip or a log file"))


def is_zip(path: Path) -> bool:
    try:
        return path.suffix.lower() == ".zip" or zipfile.is_zipfile(path)
    except OSError:
        return False


def open_fs(path: Path, limits: Limits) -> BundleFS:
    regular_or_dir(path)
    if path.is_dir():
        return DirFS(path, limits)
    if is_zip(path):
        return ZipFS(path, limits)
    raise BundleError(Problem(
        "bundle.not_a_bundle", "not a directory, a .zip or a known sensor log", file=str(path),
        hint="pass a bundle directory, a bundle .zip, a GnssLogger .txt or a Sensor Logger folder"))
