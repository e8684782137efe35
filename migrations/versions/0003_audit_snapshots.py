"""audit: job input snapshots, audit event details

Revision ID: 0003_audit
Revises: 0002_tokens
Create Date: 2026-12-17 08:30:00
"""
from alembic import op
import sqlalchemy as sa


revision = '0003_audit'
down_revision = '0002_tokens'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table('job_snapshots',
    sa.Column('job_id', sa.String(length=32), nullable=False),
    sa.Column('workspace_id', sa.String(length=64), nullable=False),
    sa.Column('job_type', sa.String(length=64), nullable=False),
    sa.Column('created_at', sa.Float(), nullable=False),
    sa.Column('submitted_by', sa.String(length=32), nullable=True),
    sa.Column('rerun_of', sa.String(length=32), nullable=True),
    sa.Column('cell_id', sa.String(length=32), nullable=True),
    sa.Column('cell_version', sa.Integer(), nullable=True),
    sa.Column('cell_name', sa.String(length=128), nullable=True),
    sa.Column('robot', sa.String(length=128), nullable=True),
    sa.Column('tool', sa.String(length=128), nullable=True),
    sa.Column('product', sa.String(length=255), nullable=True),
    sa.Column('workpiece_sha256', sa.String(length=64), nullable=True),
    sa.Column('inputs_sha256', sa.String(length=64), nullable=False),
    sa.Column('software_version', sa.String(length=32), nullable=False),
    sa.Column('snapshot', sa.JSON(), nullable=False),
    sa.ForeignKeyConstraint(['job_id'], ['jobs.id'], ),
    sa.PrimaryKeyConstraint('job_id')
    )
    with op.batch_alter_table('job_snapshots', schema=None) as batch_op:
        batch_op.create_index('ix_job_snapshots_ws_cell', ['workspace_id', 'cell_id'], unique=False)
        batch_op.create_index('ix_job_snapshots_ws_created', ['workspace_id', 'created_at'], unique=False)
        batch_op.create_index('ix_job_snapshots_ws_workpiece', ['workspace_id', 'workpiece_sha256'], unique=False)

    with op.batch_alter_table('audit_events', schema=None) as batch_op:
        batch_op.add_column(sa.Column('details', sa.JSON(), nullable=True))
        batch_op.create_index('ix_audit_events_ws_at', ['workspace_id', 'at'], unique=False)


def downgrade() -> None:
    with op.batch_alter_table('audit_events', schema=None) as batch_op:
        batch_op.drop_index('ix_audit_events_ws_at')
        batch_op.drop_column('details')

    with op.batch_alter_table('job_snapshots', schema=None) as batch_op:
        batch_op.drop_index('ix_job_snapshots_ws_workpiece')
        batch_op.drop_index('ix_job_snapshots_ws_created')
        batch_op.drop_index('ix_job_snapshots_ws_cell')

    op.drop_table('job_snapshots')
