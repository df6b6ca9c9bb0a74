"""ix_map_changes_geom leaves the keeps out (a partial GiST index): 96 % of the history's
rows are keeps, found by object and by revision, never by place; the changes a map's users
see (add, delete, move, update) keep their spatial index.

Revision ID: 0009
Revises: 0008
Create Date: 2026-12-22 13:20:00.000000
"""
from alembic import op
import sqlalchemy as sa

revision = '0009'
down_revision = '0008'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.drop_index('ix_map_changes_geom', table_name='map_changes', postgresql_using='gist')
    op.create_index('ix_map_changes_geom', 'map_changes', ['geom'], unique=False,
                    postgresql_using='gist', postgresql_where=sa.text("kind <> 'keep'"))


def downgrade() -> None:
    op.drop_index('ix_map_changes_geom', table_name='map_changes', postgresql_using='gist')
    op.create_index('ix_map_changes_geom', 'map_changes', ['geom'], unique=False,
                    postgresql_using='gist')
