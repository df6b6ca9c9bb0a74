"""review: change proposals tied to map changes (status, version for ETags, comment) and every
decision on them. The 0001 change_proposals had no code behind it and no rows: it is
replaced, not altered.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-12 20:28:37.932618
"""
from alembic import op
import sqlalchemy as sa
from sqlalchemy.dialects import postgresql

revision = '0004'
down_revision = '0003'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.drop_table('change_proposals')
    sa.Enum(name='proposal_status').drop(op.get_bind(), checkfirst=True)
    op.create_table('change_proposals',
    sa.Column('proposal_id', sa.BigInteger(), autoincrement=True, nullable=False),
    sa.Column('change_id', sa.BigInteger(), nullable=False),
    sa.Column('revision', sa.Integer(), nullable=False),
    sa.Column('kind', sa.String(length=16), nullable=False),
    sa.Column('object_id', sa.String(length=128), nullable=False),
    sa.Column('status', sa.String(length=16), nullable=False),
    sa.Column('version', sa.Integer(), nullable=False),
    sa.Column('comment', sa.Text(), nullable=True),
    sa.Column('created_at', sa.DateTime(timezone=True), server_default=sa.text('now()'), nullable=False),
    sa.Column('decided_at', sa.DateTime(timezone=True), nullable=True),
    sa.ForeignKeyConstraint(['change_id'], ['map_changes.change_id'], name=op.f('fk_change_proposals_change_id')),
    sa.PrimaryKeyConstraint('proposal_id', name=op.f('pk_change_proposals')),
    sa.UniqueConstraint('change_id', name=op.f('uq_change_proposals_change_id'))
    )
    op.create_index('ix_change_proposals_object_id', 'change_proposals', ['object_id'], unique=False)
    op.create_index('ix_change_proposals_status', 'change_proposals', ['status'], unique=False)
    op.create_table('review_decisions',
    sa.Column('decision_id', sa.BigInteger(), autoincrement=True, nullable=False),
    sa.Column('proposal_id', sa.BigInteger(), nullable=False),
    sa.Column('action', sa.String(length=16), nullable=False),
    sa.Column('from_status', sa.String(length=16), nullable=True),
    sa.Column('to_status', sa.String(length=16), nullable=False),
    sa.Column('comment', sa.Text(), nullable=False),
    sa.Column('reviewer', sa.String(length=64), nullable=False),
    sa.Column('decided_at', sa.DateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['proposal_id'], ['change_proposals.proposal_id'], name=op.f('fk_review_decisions_proposal_id')),
    sa.PrimaryKeyConstraint('decision_id', name=op.f('pk_review_decisions'))
    )
    op.create_index('ix_review_decisions_proposal_id', 'review_decisions', ['proposal_id'], unique=False)


def downgrade() -> None:
    op.drop_index('ix_review_decisions_proposal_id', table_name='review_decisions')
    op.drop_table('review_decisions')
    op.drop_index('ix_change_proposals_status', table_name='change_proposals')
    op.drop_index('ix_change_proposals_object_id', table_name='change_proposals')
    op.drop_table('change_proposals')
    op.create_table('change_proposals',
    sa.Column('proposal_id', sa.BigInteger(), autoincrement=True, nullable=False),
    sa.Column('kind', sa.String(length=16), nullable=False),
    sa.Column('object_id', sa.String(length=128), nullable=False),
    sa.Column('evidence', postgresql.JSONB(astext_type=sa.Text()), nullable=False),
    sa.Column('status', sa.Enum('pending', 'approved', 'rejected', 'applied', name='proposal_status'), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), server_default=sa.text('now()'), nullable=False),
    sa.Column('decided_at', sa.DateTime(timezone=True), nullable=True),
    sa.PrimaryKeyConstraint('proposal_id', name=op.f('pk_change_proposals'))
    )
