"""GoPro's GPMF telemetry (github.com/gopro/gpmf-parser, README "GPMF"): KLV parsing.

Each KLV is a four-character key, a type character, a structure size (1 byte), a repeat
count (2 bytes, big-endian) and ``size x repeat`` bytes of big-endian payload, padded to a
multiple of 4. Type ``\\0`` nests further KLVs (``DEVC`` devices, ``STRM`` streams); type
``?`` is a structure whose field types a preceding ``TYPE`` gives. Inside a stream, the
"sticky" properties (``SCAL``, ``TYPE``, ``ORIN``, ``GPSU``, ...) precede the data they modify.
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass, field

import numpy as np

from hdmap.bundle.model import F64

#: type character -> numpy dtype (big-endian); 'c' and 'U' are text, '?' needs TYPE
DTYPES: dict[str, str] = {"b": "i1", "B": "u1", "s": ">i2", "S": ">u2", "l": ">i4", "L": ">u4",
                          "j": ">i8", "J": ">u8", "f": ">f4", "d": ">f8", "q": ">u4", "Q": ">u8",
                          "F": "S4", "G": "S16", "c": "S1", "U": "S16"}
FIXED_POINT = {"q": (">i4", 2.0**16), "Q": (">i8", 2.0**32)}
#: keys that hold a stream's samples (everything else in a STRM is a property)
DATA_KEYS = {"GPS5", "GPS9", "ACCL", "GYRO", "GRAV", "CORI", "MAGN"}


class GpmfError(ValueError):
    """A payload that does not follow the KLV layout (where, and why)."""


@dataclass(frozen=True, slots=True)
class Klv:
    key: str
    type: str
    size: int
    repeat: int
    data: bytes


def parse_klv(buf: bytes, start: int = 0, end: int | None = None) -> list[Klv]:
    """The KLVs in ``buf[start:end]``, one nesting level."""
    end = len(buf) if end is None else end
    out, pos = [], start
    while pos + 8 <= end:
        key_b, type_b, size, repeat = struct.unpack_from(">4scBH", buf, pos)
        n = size * repeat
        if pos + 8 + n > end:
            raise GpmfError(f"KLV '{key_b.decode('latin-1')}' at byte {pos} declares {n} bytes, "
                            f"{end - pos - 8} remain")
        out.append(Klv(key_b.decode("latin-1"), type_b.decode("latin-1"), size, repeat,
                       buf[pos + 8:pos + 8 + n]))
        pos += 8 + (n + 3) // 4 * 4
    return out


def nested(klv: Klv) -> list[Klv]:
    return parse_klv(klv.data) if klv.type == "\0" else []


def text(klv: Klv) -> str:
    return klv.data.split(b"\0", 1)[0].decode("latin-1").strip()


def type_dtype(type_string: str) -> np.dtype:
    """The structured dtype of a ``TYPE`` string, e.g. ``lllllllSS`` (``f[8]`` arrays too)."""
    fields: list[tuple[str, str] | tuple[str, str, tuple[int]]] = []
    for i, (ch, count) in enumerate(re.findall(r"(.)(?:\[(\d+)\])?", type_string)):
        if ch not in DTYPES:
            raise GpmfError(f"TYPE {type_string!r} has the unknown type character {ch!r}")
        fields.append((f"f{i}", DTYPES[ch], (int(count),)) if count else (f"f{i}", DTYPES[ch]))
    return np.dtype(fields)


def numbers(klv: Klv, type_string: str | None = None) -> F64:
    """A numeric KLV as an (repeat, fields) float64 array, unscaled."""
    if klv.type == "?":
        if type_string is None:
            raise GpmfError(f"'{klv.key}' is a structure with no TYPE before it")
        dt = type_dtype(type_string)
        if dt.itemsize != klv.size:
            raise GpmfError(f"'{klv.key}' samples are {klv.size} bytes, TYPE "
                            f"{type_string!r} describes {dt.itemsize}")
        rec = np.frombuffer(klv.data, dtype=dt, count=klv.repeat)
        cols = [np.asarray(rec[name], dtype=np.float64).reshape(klv.repeat, -1)
                for name in dt.names or ()]
        return np.concatenate(cols, axis=1) if cols else np.empty((klv.repeat, 0))
    dtype = DTYPES.get(klv.type)
    if dtype is None or dtype.startswith("S"):
        raise GpmfError(f"'{klv.key}' has the non-numeric type {klv.type!r}")
    item = np.dtype(dtype).itemsize
    if klv.size % item:
        raise GpmfError(f"'{klv.key}' structure size {klv.size} is not a multiple of {item}")
    if klv.type in FIXED_POINT:  # Q15.16 / Q31.32: signed integer over 2^16 / 2^32
        signed, divisor = FIXED_POINT[klv.type]
        values = np.frombuffer(klv.data, dtype=signed) / divisor
    else:
        values = np.frombuffer(klv.data, dtype=dtype).astype(np.float64)
    return values.reshape(klv.repeat, klv.size // item)


@dataclass(slots=True)
class Stream:
    """One stream's data KLV in one payload, with the properties that precede it."""

    key: str
    values: F64  # (n, fields), scaled by SCAL
    props: dict[str, Klv] = field(default_factory=dict)


def scaled(values: F64, scal: Klv | None) -> F64:
    if scal is None:
        return values
    s = numbers(scal).reshape(-1)
    s = np.where(s == 0, 1.0, s)
    if s.size not in (1, values.shape[1]):
        raise GpmfError(f"SCAL has {s.size} divisors for {values.shape[1]} fields")
    return values / s


def streams(payload: bytes) -> tuple[list[Stream], dict[str, str]]:
    """The data streams of one payload (every device's), and the devices' text properties
    (``DVNM``, ``VFOV``, ...) by key."""
    found: list[Stream] = []
    names: dict[str, str] = {}
    for dev in parse_klv(payload):
        for klv in nested(dev):
            if klv.type == "c" and klv.key not in names:
                names[klv.key] = text(klv)
            if klv.key != "STRM":
                continue
            props: dict[str, Klv] = {}
            for item in nested(klv):
                if item.key not in DATA_KEYS:
                    props[item.key] = item
                    continue
                type_string = text(props["TYPE"]) if "TYPE" in props else None
                raw = numbers(item, type_string)
                found.append(Stream(item.key, scaled(raw, props.get("SCAL")), dict(props)))
    return found, names


def find_text(payload: bytes, key: str, depth: int = 4) -> str | None:
    """The first text KLV ``key`` anywhere in ``payload`` (e.g. ``VFOV`` in moov/udta/GPMF)."""
    try:
        items = parse_klv(payload)
    except GpmfError:
        return None
    for klv in items:
        if klv.key == key and klv.type == "c":
            return text(klv)
        if klv.type == "\0" and depth > 0:
            got = find_text(klv.data, key, depth - 1)
            if got is not None:
                return got
    return None
