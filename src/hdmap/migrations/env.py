"""Alembic environment for hdmap (PostGIS). The URL comes from ``hdmap db upgrade --map URL``
(``config.attributes['url']``) or the ``HDMAP_MAP_URL`` environment variable."""

from __future__ import annotations

import os

from alembic import context
from geoalchemy2 import alembic_helpers
from sqlalchemy import Connection

from hdmap.migrations.filters import include_object
from hdmap.store.schema import metadata
from hdmap.store.sql import make_engine


def configure(conn: Connection) -> None:
    context.configure(connection=conn, target_metadata=metadata, include_object=include_object,
                      process_revision_directives=alembic_helpers.writer,
                      render_item=alembic_helpers.render_item, compare_type=True)


def run() -> None:
    conn = context.config.attributes.get("connection")
    if conn is not None:
        configure(conn)
        with context.begin_transaction():
            context.run_migrations()
        return
    url = context.config.attributes.get("url") or os.environ["HDMAP_MAP_URL"]
    with make_engine(url).connect() as conn:
        configure(conn)
        with context.begin_transaction():
            context.run_migrations()


run()
