"""Session rows: one per uploaded session id, with its bundle's key and sha256, its job, and
(once perceived) its time span and trajectory."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from sqlalchemy import Connection, Engine, RowMapping, insert, select, update

from hdmap.service.db import as_utc, now, transaction
from hdmap.store.schema import metadata

_T = metadata.tables["sessions"]
_J = metadata.tables["jobs"]


@dataclass(slots=True)
class SessionInfo:
    session_id: str
    device_id: str
    key_id: str | None
    bundle_key: str
    sha256: str
    bytes: int
    job_id: str | None
    t_start_ns: int | None
    t_end_ns: int | None
    trajectory: list[Any] | None
    created_at: datetime

    @staticmethod
    def from_row(r: Any) -> SessionInfo:
        m = dict(r._mapping)
        m["created_at"] = as_utc(m["created_at"])
        return SessionInfo(**m)

    def to_dict(self) -> dict[str, Any]:
        return {"session_id": self.session_id, "device_id": self.device_id,
                "sha256": self.sha256, "bytes": self.bytes, "job_id": self.job_id,
                "t_start_ns": self.t_start_ns, "t_end_ns": self.t_end_ns,
                "created_at": self.created_at.isoformat().replace("+00:00", "Z")}


class SessionStore:
    def __init__(self, engine: Engine) -> None:
        self.engine = engine

    def get(self, session_id: str) -> SessionInfo | None:
        row = transaction(self.engine, lambda c: self.get_in(c, session_id))
        return row

    def most_recent(self, session_ids: Sequence[str], n: int) -> list[str]:
        """Of ``session_ids``, the ``n`` recorded last (latest ``t_start_ns`` first); ids
        without a row or a time yet come after those, in the order given. One query."""
        ids = list(dict.fromkeys(session_ids))
        if len(ids) <= n:
            return ids
        sql = (select(_T.c.session_id).where(_T.c.session_id.in_(ids),
                                             _T.c.t_start_ns.is_not(None))
               .order_by(_T.c.t_start_ns.desc(), _T.c.session_id).limit(n))
        with self.engine.connect() as c:
            timed = [str(r[0]) for r in c.execute(sql)]
        known = set(timed)
        return (timed + [s for s in ids if s not in known])[:n]

    def with_jobs(self, session_id: str | None = None,
                  device_id: str | None = None) -> list[RowMapping]:
        """Sessions (one, or a device's, or all; by session id) with their trajectory and
        their job's state and result: the ``sessions`` collection's rows."""
        sql = (select(_T.c.session_id, _T.c.device_id, _T.c.t_start_ns, _T.c.t_end_ns,
                      _T.c.job_id, _T.c.trajectory, _J.c.state.label("job_state"),
                      _J.c.result.label("job_result"))
               .select_from(_T.outerjoin(_J, _J.c.job_id == _T.c.job_id))
               .order_by(_T.c.session_id))
        if session_id is not None:
            sql = sql.where(_T.c.session_id == session_id)
        if device_id is not None:
            sql = sql.where(_T.c.device_id == device_id)
        with self.engine.connect() as c:
            return [r._mapping for r in c.execute(sql)]

    @staticmethod
    def get_in(c: Connection, session_id: str) -> SessionInfo | None:
        row = c.execute(select(_T).where(_T.c.session_id == session_id)).first()
        return None if row is None else SessionInfo.from_row(row)

    @staticmethod
    def insert(c: Connection, session_id: str, device_id: str, key_id: str | None,
               bundle_key: str, sha256: str, size: int, job_id: str) -> None:
        c.execute(insert(_T).values(session_id=session_id, device_id=device_id, key_id=key_id,
                                    bundle_key=bundle_key, sha256=sha256, bytes=size,
                                    job_id=job_id, created_at=now()))

    def set_track(self, session_id: str, trajectory: list[list[float]]) -> None:
        t = [int(p[3]) for p in trajectory]
        transaction(self.engine, lambda c: c.execute(update(_T).where(
            _T.c.session_id == session_id).values(
                trajectory=trajectory, t_start_ns=min(t) if t else None,
                t_end_ns=max(t) if t else None)))
