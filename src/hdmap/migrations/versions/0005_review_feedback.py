"""review feedback: who made a proposal's last decision, and what a rejected add or delete
tells the engine (class, position, the sessions behind it) while it stays rejected.

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-20 10:00:00.000000
"""
from alembic import op
import sqlalchemy as sa
from sqlalchemy.dialects import postgresql

revision = '0005'
down_revision = '0004'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column('change_proposals', sa.Column('decided_by', sa.String(length=64), nullable=True))
    op.add_column('change_proposals', sa.Column('feedback', postgresql.JSONB(astext_type=sa.Text()), nullable=True))
    op.execute("UPDATE change_proposals p SET decided_by = d.reviewer FROM review_decisions d "
               "WHERE d.decision_id = (SELECT max(decision_id) FROM review_decisions e "
               "WHERE e.proposal_id = p.proposal_id)")


def downgrade() -> None:
    op.drop_column('change_proposals', 'feedback')
    op.drop_column('change_proposals', 'decided_by')
