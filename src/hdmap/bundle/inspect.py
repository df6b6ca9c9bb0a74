"""``hdmap inspect``: what streams a session holds, how many rows, over what time."""

from __future__ import annotations

from typing import Any

from hdmap.bundle.model import GnssTrack, Session


def stream_stats(session: Session) -> dict[str, Any]:
    """``{"source": ..., "streams": {name: {rows, skipped, t_start_ns, t_end_ns, ...}}}``."""
    streams: dict[str, Any] = {}
    for name, s in session.streams().items():
        entry: dict[str, Any] = {
            "rows": len(s), "skipped": s.skipped, "damaged_values": s.damaged_values,
            "file": s.file,
            "t_start_ns": int(s.t_ns.min()) if len(s) else None,
            "t_end_ns": int(s.t_ns.max()) if len(s) else None,
        }
        if isinstance(s, GnssTrack):
            entry["providers"] = s.providers()
        streams[name] = entry
    return {"path": session.path, "source": session.source,
            "session_id": session.session_id or None, "streams": streams,
            "warnings": len([p for p in session.problems if p.severity == "warning"]),
            "errors": len(session.errors)}
