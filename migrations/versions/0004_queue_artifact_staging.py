"""artifact staging per attempt, unique artifact names per job, quota index

Revision ID: 0004_queue
Revises: 0003_audit
Create Date: 2026-12-17 08:40:00
"""
from alembic import op
import sqlalchemy as sa


revision = '0004_queue'
down_revision = '0003_audit'
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table('artifact_links', schema=None) as batch_op:
        batch_op.add_column(sa.Column('attempt', sa.Integer(), nullable=True))
        # existing links stay visible: they belong to finished jobs or uploads
        batch_op.add_column(sa.Column('visible', sa.Boolean(), nullable=False,
                                      server_default=sa.true()))
        batch_op.create_unique_constraint('uq_artifact_links_job_name',
                                          ['job_id', 'attempt', 'name'])
    with op.batch_alter_table('jobs', schema=None) as batch_op:
        batch_op.create_index('ix_jobs_ws_state', ['workspace_id', 'state'], unique=False)


def downgrade() -> None:
    with op.batch_alter_table('jobs', schema=None) as batch_op:
        batch_op.drop_index('ix_jobs_ws_state')
    with op.batch_alter_table('artifact_links', schema=None) as batch_op:
        batch_op.drop_constraint('uq_artifact_links_job_name', type_='unique')
        batch_op.drop_column('visible')
        batch_op.drop_column('attempt')
