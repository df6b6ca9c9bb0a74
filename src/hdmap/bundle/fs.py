"""Read-only access to a bundle that is a directory or a ``.zip``, with the zip's safety checks.

A zip is checked before anything in it is read: entries escaping the bundle (``../``,
absolute paths, drive letters), symbolic links, total uncompressed size and compression ratio
(zip bombs). A problem here stops the read: nothing of an unsafe zip is extracted.
"""

from __future__ import annotations

import stat
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

from hdmap.errors import BundleError, Problem


@dataclass(frozen=True, slots=True)
class Limits:
    """Size limits for one bundle (bytes); a larger bundle is rejected before it is read."""

    max_bundle_bytes: int = 8 * 1024**3
    max_uncompressed_bytes: int = 16 * 1024**3
    max_zip_ratio: float = 200.0


class BundleFS:
    """Names are POSIX paths relative to the bundle root."""

    root: str

    def names(self) -> list[str]:
        raise NotImplementedError

    def exists(self, name: str) -> bool:
        return name in self._name_set()

    def read_bytes(self, name: str) -> bytes:
        raise NotImplementedError

    def local_path(self, name: str) -> Path:
        """A real file path for ``name`` (zip members are extracted to a temporary file)."""
        raise NotImplementedError

    def _name_set(self) -> set[str]:
        cached: set[str] | None = getattr(self, "_names_cache", None)
        if cached is None:
            cached = set(self.names())
            self._names_cache = cached
        return cached


class DirFS(BundleFS):
    def __init__(self, root: Path, limits: Limits) -> None:
        self.root = str(root)
        self._root = root
        self._names = sorted(
            p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file()
        )
        total = sum((root / n).stat().st_size for n in self._names)
        if total > limits.max_bundle_bytes:
            raise BundleError(Problem(
                "bundle.too_large", f"bundle holds {total} bytes, over the limit of "
                f"{limits.max_bundle_bytes}", file=self.root,
                hint="split the recording into shorter sessions or lower the frame rate"))

    def names(self) -> list[str]:
        return list(self._names)

    def read_bytes(self, name: str) -> bytes:
        return (self._root / name).read_bytes()

    def local_path(self, name: str) -> Path:
        return self._root / name


def _unsafe_name(name: str) -> bool:
    p = PurePosixPath(name.replace("\\", "/"))
    return name.startswith(("/", "\\")) or ".." in p.parts or (len(name) > 1 and name[1] == ":")


class ZipFS(BundleFS):
    def __init__(self, path: Path, limits: Limits) -> None:
        self.root = str(path)
        size = path.stat().st_size
        if size > limits.max_bundle_bytes:
            raise BundleError(Problem(
                "bundle.too_large", f"zip is {size} bytes, over the limit of "
                f"{limits.max_bundle_bytes}", file=self.root,
                hint="split the recording into shorter sessions or lower the frame rate"))
        try:
            self._zip = zipfile.ZipFile(path)
        except (zipfile.BadZipFile, OSError) as exc:
            raise BundleError(Problem(
                "zip.bad_zip", f"not a readable zip archive ({exc})", file=self.root,
                hint="upload the bundle again; the archive is damaged or truncated")) from exc
        self._tmp: tempfile.TemporaryDirectory[str] | None = None
        problems = self._check(limits)
        if problems:
            self._zip.close()
            raise BundleError(problems)
        infos = [i for i in self._zip.infolist() if not i.is_dir()]
        prefix = _common_root([i.filename for i in infos])
        self._prefix = prefix
        self._names = sorted(i.filename[len(prefix):] for i in infos)

    def _check(self, limits: Limits) -> list[Problem]:
        problems: list[Problem] = []
        total = 0
        total_compressed = 0
        for info in self._zip.infolist():
            mode = info.external_attr >> 16
            if _unsafe_name(info.filename):
                problems.append(Problem(
                    "zip.unsafe_path", f"entry {info.filename!r} points outside the bundle",
                    file=self.root, hint="zip the bundle with paths relative to its root"))
            if stat.S_ISLNK(mode):
                problems.append(Problem(
                    "zip.link", f"entry {info.filename!r} is a symbolic link", file=self.root,
                    hint="store files themselves, not links"))
            total += info.file_size
            total_compressed += info.compress_size
            if info.file_size > 1_000_000 and info.file_size > limits.max_zip_ratio * max(
                    info.compress_size, 1):
                problems.append(Problem(
                    "zip.bomb_ratio", f"entry {info.filename!r} expands "
                    f"{info.file_size / max(info.compress_size, 1):.0f}x, over the limit of "
                    f"{limits.max_zip_ratio:.0f}x", file=self.root,
                    hint="this does not look like a recording; re-export the bundle"))
        if total > limits.max_uncompressed_bytes:
            problems.append(Problem(
                "zip.too_large", f"entries expand to {total} bytes, over the limit of "
                f"{limits.max_uncompressed_bytes}", file=self.root,
                hint="split the recording into shorter sessions"))
        return problems

    def names(self) -> list[str]:
        return list(self._names)

    def read_bytes(self, name: str) -> bytes:
        return self._zip.read(self._prefix + name)

    def local_path(self, name: str) -> Path:
        if self._tmp is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="hdmap-zip-")
        out = Path(self._tmp.name) / name
        if not out.exists():
            out.parent.mkdir(parents=True, exist_ok=True)
            with self._zip.open(self._prefix + name) as src, out.open("wb") as dst:
                while chunk := src.read(1 << 20):
                    dst.write(chunk)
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


def open_fs(path: Path, limits: Limits) -> BundleFS:
    if path.is_dir():
        return DirFS(path, limits)
    if zipfile.is_zipfile(path) or path.suffix.lower() == ".zip":
        return ZipFS(path, limits)
    raise BundleError(Problem(
        "bundle.not_a_bundle", "not a directory, a .zip or a known sensor log", file=str(path),
        hint="pass a bundle directory, a bundle .zip, a GnssLogger .txt or a Sensor Logger folder"))
