"""incremental apply: the existence estimate per object, the session check's verdict per
session, the matched confidences behind promote's floor, and the engine state (the frozen
detection model), and which sessions faced a pending cluster's point.

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-22 05:30:00.000000
"""
from alembic import op
import sqlalchemy as sa
from sqlalchemy.dialects import postgresql

revision = '0006'
down_revision = '0005'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column('map_objects', sa.Column('existence_llr', sa.Float(), server_default='0',
                                           nullable=False))
    op.add_column('session_evidence', sa.Column('quarantined', sa.Boolean(),
                                                server_default=sa.false(), nullable=False))
    op.create_index('ix_session_evidence_t_ns', 'session_evidence', ['t_ns', 'session_id'],
                    unique=False)
    op.create_table(
        'matched_confidences',
        sa.Column('id', sa.BigInteger(), autoincrement=True, nullable=False),
        sa.Column('session_id', sa.String(length=64), nullable=False),
        sa.Column('cls', sa.String(length=64), nullable=False),
        sa.Column('confidence', sa.Float(), nullable=False),
        sa.ForeignKeyConstraint(['session_id'], ['session_evidence.session_id'],
                                name='fk_matched_confidences_session_id'),
        sa.PrimaryKeyConstraint('id', name='pk_matched_confidences'))
    op.create_index('ix_matched_confidences_session_id', 'matched_confidences',
                    ['session_id'], unique=False)
    op.create_index('ix_matched_confidences_cls', 'matched_confidences', ['cls'], unique=False)
    op.create_table(
        'engine_state',
        sa.Column('key', sa.String(length=64), nullable=False),
        sa.Column('value', sa.Text(), nullable=False),
        sa.PrimaryKeyConstraint('key', name='pk_engine_state'))
    op.create_table(
        'facing_cache',
        sa.Column('key', sa.Text(), nullable=False),
        sa.Column('sessions', postgresql.JSONB(astext_type=sa.Text()), nullable=False),
        sa.Column('t_ns', sa.BigInteger(), nullable=False),
        sa.Column('session_id', sa.String(length=64), nullable=False),
        sa.PrimaryKeyConstraint('key', name='pk_facing_cache'))


def downgrade() -> None:
    op.drop_table('facing_cache')
    op.drop_table('engine_state')
    op.drop_index('ix_matched_confidences_cls', table_name='matched_confidences')
    op.drop_index('ix_matched_confidences_session_id', table_name='matched_confidences')
    op.drop_table('matched_confidences')
    op.drop_index('ix_session_evidence_t_ns', table_name='session_evidence')
    op.drop_column('session_evidence', 'quarantined')
    op.drop_column('map_objects', 'existence_llr')
