"""Guards for text a user hands us: encoding, line length, and what we echo back.

Every text file of a bundle (CSV, JSON, GnssLogger log) goes through :func:`checked_text`
before a parser sees it: empty files, UTF-16/32 (with or without a BOM), binary garbage,
invalid UTF-8 and over-long lines become one :class:`Problem` each instead of a traceback, a
hang or a gigabyte of memory. A UTF-8 BOM is accepted and dropped; ``\\r\\n``, ``\\n`` and ``\\r``
line endings, mixed, are all accepted.

Whatever we echo from the input in a message (a cell, a header, a file name, an exception's
text) goes through :func:`shown`: control and format characters (terminal escape codes, bidi
overrides) are escaped, never passed on raw, and the text is cut to :data:`ECHO_CHARS`.
"""

from __future__ import annotations

import codecs
import dataclasses

import numpy as np

from hdmap.errors import BundleError, Problem, Severity

ECHO_CHARS = 200  # characters of user input quoted in one message
MESSAGE_CHARS = 1000  # a whole message (ours plus the quotes)
MAX_LINE_BYTES = 64 * 1024  # longest line of a text file (GnssLogger's Raw rows are ~400)
_CHUNK = 16 * 1024 * 1024
_BOMS = ((codecs.BOM_UTF32_LE, "UTF-32"), (codecs.BOM_UTF32_BE, "UTF-32"),
         (codecs.BOM_UTF16_LE, "UTF-16"), (codecs.BOM_UTF16_BE, "UTF-16"))


def _escape_char(ch: str) -> str:
    code = ord(ch)
    if code < 0x100:
        return f"\\x{code:02x}"
    return f"\\u{code:04x}" if code < 0x10000 else f"\\U{code:08x}"


def escaped(text: str) -> str:
    """``text`` with every control, format, surrogate or unassigned character escaped."""
    if text.isprintable():
        return text
    return "".join(ch if ch.isprintable() or ch == " " else _escape_char(ch) for ch in text)


def shown(value: object, limit: int = ECHO_CHARS) -> str:
    """``value`` as safe text for a message: escaped, at most ``limit`` characters (+ a note)."""
    text = value if isinstance(value, str) else str(value)
    cut = len(text) > limit
    out = escaped(text[:limit])
    return out + (f"... ({len(text) - limit} more characters)" if cut else "")


def quoted(value: object, limit: int = ECHO_CHARS) -> str:
    """``shown`` in single quotes, for a value taken from the input."""
    return "'" + shown(value, limit) + "'"


def clean_problem(p: Problem) -> Problem:
    """``p`` with message, file and hint escaped and bounded (the last guard before output)."""
    msg = shown(p.message, MESSAGE_CHARS)
    file = None if p.file is None else shown(p.file, ECHO_CHARS)
    hint = None if p.hint is None else shown(p.hint, MESSAGE_CHARS)
    if (msg, file, hint) == (p.message, p.file, p.hint):
        return p
    return dataclasses.replace(p, message=msg, file=file, hint=hint)


MAX_PER_CODE = 50  # problems listed per code; one more says how many were left out


def clean_problems(problems: list[Problem]) -> list[Problem]:
    """Every problem cleaned (:func:`clean_problem`), at most :data:`MAX_PER_CODE` per code
    and file, and one summary per code and file for the rest (a bundle with 50,000 unknown
    files gives 51 problems, not 50,000)."""
    out: list[Problem] = []
    counts: dict[tuple[str, str | None, Severity], int] = {}
    for p in problems:
        key = (p.code, None if p.code.startswith("bundle.") else p.file, p.severity)
        counts[key] = counts.get(key, 0) + 1
        if counts[key] <= MAX_PER_CODE:
            out.append(clean_problem(p))
    for (code, file, severity), n in counts.items():
        if n > MAX_PER_CODE:
            out.append(clean_problem(Problem(
                code, f"{n - MAX_PER_CODE} more problems with this code are not listed "
                f"({n} in all)", file=file, severity=severity,
                hint="fix the ones listed, then validate again")))
    return out


def _problem(code: str, message: str, file: str, hint: str, row: int | None = None) -> BundleError:
    return BundleError(Problem(code, message, file=file, row=row, hint=hint))


def checked_text(data: bytes, file: str, max_line_bytes: int = MAX_LINE_BYTES) -> bytes:
    """``data`` if it is non-empty UTF-8 text with bounded lines (a UTF-8 BOM dropped).

    Raises :class:`BundleError`: ``bundle.empty_file``, ``bundle.bad_encoding`` (UTF-16/32,
    NUL bytes, invalid UTF-8) or ``bundle.line_too_long``. Time and memory are linear in the
    size, in 16 MB chunks.
    """
    if not data:
        raise _problem("bundle.empty_file", "file is empty (0 bytes)", file,
                       "write the file's header and rows, or leave the file out")
    for bom, name in _BOMS:
        if data.startswith(bom):
            raise _problem("bundle.bad_encoding", f"file is {name} text (it starts with a {name} "
                           "byte-order mark); bundle text files are UTF-8", file,
                           "save the file as UTF-8 (without a byte-order mark)")
    if data.startswith(codecs.BOM_UTF8):
        data = data[len(codecs.BOM_UTF8):]
    decoder = codecs.getincrementaldecoder("utf-8")()
    view = memoryview(data)
    line_start = 0  # offset where the current line began
    line_no = 1
    for start in range(0, len(data), _CHUNK):
        chunk = view[start:start + _CHUNK]
        arr = np.frombuffer(chunk, dtype=np.uint8)
        nul = np.flatnonzero(arr == 0)
        if nul.size:
            where = start + int(nul[0])
            raise _problem("bundle.bad_encoding", f"file holds a NUL byte at offset {where}: "
                           "binary data or UTF-16 text, not UTF-8 text", file,
                           "save the file as UTF-8 text; binary data does not belong here",
                           row=line_no + int(np.count_nonzero(arr[:nul[0]] == 10)))
        ends = np.flatnonzero((arr == 10) | (arr == 13))
        if ends.size:
            lengths = np.diff(np.concatenate(([line_start - start], ends + 1))) - 1
            too_long = np.flatnonzero(lengths > max_line_bytes)
            if too_long.size:
                end = int(ends[too_long[0]])
                raise _line_too_long(file, line_no + int(np.count_nonzero(arr[:end] == 10)),
                                     max_line_bytes)
            line_start = start + int(ends[-1]) + 1
            line_no += int(np.count_nonzero(arr == 10))
        if start + len(chunk) - line_start > max_line_bytes:
            raise _line_too_long(file, line_no, max_line_bytes)
        try:
            decoder.decode(chunk, final=False)
        except UnicodeDecodeError as exc:
            raise _bad_utf8(file, start + exc.start) from exc
    try:
        decoder.decode(b"", final=True)
    except UnicodeDecodeError as exc:
        raise _bad_utf8(file, len(data) - 1) from exc
    return data


def _line_too_long(file: str, line_no: int, limit: int) -> BundleError:
    return _problem("bundle.line_too_long", f"a line is longer than {limit} bytes "
                    "(a text file without line breaks, or not a text file at all)", file,
                    "write one record per line; check the export", row=line_no)


def _bad_utf8(file: str, offset: int) -> BundleError:
    return _problem("bundle.bad_encoding", f"bytes at offset {offset} are not UTF-8 text",
                    file, "save the file as UTF-8 text")
