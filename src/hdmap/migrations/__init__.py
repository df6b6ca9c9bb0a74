"""Alembic migrations of the PostGIS schema, shipped in the package (found with
``importlib.resources`` by :func:`hdmap.store.migrate.migrations_dir`). Alembic loads
``env.py`` and ``versions/`` by path; nothing imports them as modules."""
