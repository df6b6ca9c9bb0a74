"""one schema: the map tables keep times as Unix ns (``*_ns`` BIGINT) as the SQLite store and
the engine do (revisions' applied time, proposals' creation and decision, decisions' time;
the microseconds a timestamptz held, times 1000), and the surveyed position gets the GiST
index the SQLite store had on it.

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-22 08:30:00.000000
"""
from alembic import op
import sqlalchemy as sa

revision = '0007'
down_revision = '0006'
branch_labels = None
depends_on = None

# (table, old timestamptz column, new ns column, nullable, the old column's server default)
TIMES = (('map_revisions', 'applied_at', 'applied_ns', False, 'now()'),
         ('change_proposals', 'created_at', 'created_ns', False, 'now()'),
         ('change_proposals', 'decided_at', 'decided_ns', True, None),
         ('review_decisions', 'decided_at', 'decided_ns', False, None))


def upgrade() -> None:
    op.drop_index('ix_map_revisions_applied_at', table_name='map_revisions')
    for table, old, new, nullable, _ in TIMES:
        op.add_column(table, sa.Column(new, sa.BigInteger(), nullable=True))
        op.execute(f'UPDATE {table} SET {new} = (EXTRACT(EPOCH FROM {old}) * 1000000)::bigint '
                   '* 1000')
        if not nullable:
            op.alter_column(table, new, nullable=False)
        op.drop_column(table, old)
    op.create_index('ix_map_revisions_applied_ns', 'map_revisions', ['applied_ns'], unique=False)
    op.create_index('ix_map_objects_survey_geom', 'map_objects', ['survey_geom'], unique=False,
                    postgresql_using='gist')


def downgrade() -> None:
    op.drop_index('ix_map_objects_survey_geom', table_name='map_objects',
                  postgresql_using='gist')
    op.drop_index('ix_map_revisions_applied_ns', table_name='map_revisions')
    for table, old, new, nullable, default in TIMES:
        op.add_column(table, sa.Column(old, sa.DateTime(timezone=True), nullable=True,
                                       server_default=None if default is None
                                       else sa.text(default)))
        op.execute(f"UPDATE {table} SET {old} = to_timestamp({new} / 1e9)")
        if not nullable:
            op.alter_column(table, old, nullable=False)
        op.drop_column(table, new)
    op.create_index('ix_map_revisions_applied_at', 'map_revisions', ['applied_at'], unique=False)
