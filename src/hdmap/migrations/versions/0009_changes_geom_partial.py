"""ix_map_changes_geom leaves the keeps out (a partial GiST index): 96 % of the history's
rows are keeps, found by object and by revision, never by place; the changes a map's users
see (add, delete, move, update) keep their spatial index.

Revision ID: 0009
Revises: 0008
Create Date: 2026-12-22 13:20:00.000000
"""
from alembic import op

revision = '0009'
down_revision = '0008'
branch_labels = None
depends_on = None


def upgrade() -> None:
    # built beside the old one without locking out the applies (CONCURRENTLY cannot run
    # inside a transaction), then swapped in by name
    with op.get_context().autocommit_block():
        op.execute("CREATE INDEX CONCURRENTLY IF NOT EXISTS ix_map_changes_geom_new ON "
                   "map_changes USING gist (geom) WHERE kind <> 'keep'")
        op.execute("DROP INDEX CONCURRENTLY IF EXISTS ix_map_changes_geom")
        op.execute("ALTER INDEX ix_map_changes_geom_new RENAME TO ix_map_changes_geom")


def downgrade() -> None:
    op.drop_index('ix_map_changes_geom', table_name='map_changes', postgresql_using='gist')
    op.create_index('ix_map_changes_geom', 'map_changes', ['geom'], unique=False,
                    postgresql_using='gist')
