"""the objects' seen_by / missed_by sets as rows (object_sessions), appended by the
incremental apply instead of rewritten whole; the JSONB columns move there.

Revision ID: 0008
Revises: 0007
Create Date: 2026-12-22 09:40:00.000000
"""
from alembic import op
import sqlalchemy as sa
from sqlalchemy.dialects import postgresql

revision = '0008'
down_revision = '0007'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        'object_sessions',
        sa.Column('object_id', sa.String(length=128), nullable=False),
        sa.Column('kind', sa.String(length=8), nullable=False),
        sa.Column('session_id', sa.String(length=64), nullable=False),
        sa.PrimaryKeyConstraint('object_id', 'kind', 'session_id', name='pk_object_sessions'))
    op.create_index('ix_object_sessions_session_id', 'object_sessions', ['session_id'],
                    unique=False)
    for kind in ('seen', 'missed'):
        op.execute(f"INSERT INTO object_sessions (object_id, kind, session_id) SELECT "
                   f"object_id, '{kind}', jsonb_array_elements_text({kind}_by) FROM map_objects "
                   "ON CONFLICT DO NOTHING")
    op.drop_column('map_objects', 'missed_by')
    op.drop_column('map_objects', 'seen_by')


def downgrade() -> None:
    for kind in ('seen', 'missed'):
        op.add_column('map_objects', sa.Column(f'{kind}_by', postgresql.JSONB(
            astext_type=sa.Text()), server_default='[]', nullable=False))
        op.execute(f"UPDATE map_objects o SET {kind}_by = s.ids FROM (SELECT object_id, "
                   "jsonb_agg(session_id ORDER BY session_id) AS ids FROM object_sessions "
                   f"WHERE kind = '{kind}' GROUP BY object_id) s WHERE s.object_id = o.object_id")
        op.alter_column('map_objects', f'{kind}_by', server_default=None)
    op.drop_index('ix_object_sessions_session_id', table_name='object_sessions')
    op.drop_table('object_sessions')
