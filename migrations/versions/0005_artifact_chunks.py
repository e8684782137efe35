"""chunked artifacts (uploads stored in pieces, bounded API memory)

Revision ID: 0005_chunks
Revises: 0004_queue
Create Date: 2026-12-22 10:00:00
"""
from alembic import op
import sqlalchemy as sa


revision = '0005_chunks'
down_revision = '0004_queue'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        'artifact_chunks',
        sa.Column('sha256', sa.String(length=64), nullable=False),
        sa.Column('seq', sa.Integer(), nullable=False),
        sa.Column('data', sa.LargeBinary(), nullable=False),
        sa.ForeignKeyConstraint(['sha256'], ['artifacts.sha256'], ondelete='CASCADE'),
        sa.PrimaryKeyConstraint('sha256', 'seq'),
    )
    with op.batch_alter_table('artifacts', schema=None) as batch_op:
        batch_op.alter_column('data', existing_type=sa.LargeBinary(), nullable=True)


def downgrade() -> None:
    # Chunked blobs are joined back into artifacts.data before the column is NOT NULL again.
    conn = op.get_bind()
    shas = [r[0] for r in conn.execute(sa.text(
        "SELECT sha256 FROM artifacts WHERE data IS NULL"))]
    for sha in shas:
        parts = conn.execute(sa.text("SELECT data FROM artifact_chunks WHERE sha256 = :s "
                                     "ORDER BY seq"), {"s": sha})
        conn.execute(sa.text("UPDATE artifacts SET data = :d WHERE sha256 = :s"),
                     {"d": b"".join(bytes(p[0]) for p in parts), "s": sha})
    with op.batch_alter_table('artifacts', schema=None) as batch_op:
        batch_op.alter_column('data', existing_type=sa.LargeBinary(), nullable=False)
    op.drop_table('artifact_chunks')
