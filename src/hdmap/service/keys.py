"""API keys with roles, stored hashed. A key reads ``hdm_<key_id>_<secret>``; only the sha256
of the whole key is stored, so a leaked database opens nothing, and the key is shown once."""

from __future__ import annotations

import hashlib
import secrets
from dataclasses import dataclass
from typing import Any, Literal

from sqlalchemy import Engine, insert, select, update

from hdmap.errors import RequestError
from hdmap.service.db import now, transaction
from hdmap.store.schema import metadata

Role = Literal["device", "analyst", "admin"]
ROLES: tuple[Role, ...] = ("device", "analyst", "admin")
_T = metadata.tables["api_keys"]


@dataclass(frozen=True, slots=True)
class Principal:
    """Who is calling: the key's id and role, and for a device key the device it stands for."""

    key_id: str
    role: Role
    device_id: str | None = None
    name: str = ""


def _hash(key: str) -> str:
    return hashlib.sha256(key.encode()).hexdigest()


def create_key(engine: Engine, role: str, name: str = "",
               device_id: str | None = None) -> tuple[Principal, str]:
    """A new key; returns the principal and the key itself (shown once, never stored)."""
    if role not in ROLES:
        raise RequestError(400, "key.bad_role", f"role {role!r} is not one of "
                           f"{', '.join(ROLES)}")
    key_id = secrets.token_hex(6)
    key = f"hdm_{key_id}_{secrets.token_urlsafe(24)}"
    dev = device_id or (f"device-{key_id}" if role == "device" else None)
    transaction(engine, lambda c: c.execute(insert(_T).values(
        key_id=key_id, name=name or f"{role} key", role=role, device_id=dev,
        key_hash=_hash(key), created_at=now())))
    return Principal(key_id, role, dev, name), key


def authenticate(engine: Engine, key: str) -> Principal | None:
    """The principal of ``key``, or None for an unknown or revoked key."""
    if not key.startswith("hdm_") or len(key) > 200:
        return None
    row = transaction(engine, lambda c: c.execute(
        select(_T).where(_T.c.key_hash == _hash(key), _T.c.revoked_at.is_(None))).first())
    if row is None:
        return None
    return Principal(row.key_id, row.role, row.device_id, row.name)


def list_keys(engine: Engine) -> list[dict[str, Any]]:
    rows = transaction(engine, lambda c: c.execute(select(
        _T.c.key_id, _T.c.name, _T.c.role, _T.c.device_id, _T.c.created_at,
        _T.c.revoked_at).order_by(_T.c.created_at)).all())
    return [dict(r._mapping) for r in rows]


def revoke_key(engine: Engine, key_id: str) -> bool:
    n = transaction(engine, lambda c: c.execute(update(_T).where(
        _T.c.key_id == key_id, _T.c.revoked_at.is_(None)).values(revoked_at=now())).rowcount)
    return bool(n)
