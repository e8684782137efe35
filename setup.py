"""Build hook only (all metadata is in pyproject.toml): ship the top-level ``migrations/``
directory inside the wheel as package data ``cellsvc/_migrations`` so an installed wheel
can run ``cellsvc db upgrade``. The source tree keeps ``migrations/`` at the top (Alembic's
usual place; an editable install reads it there)."""

from __future__ import annotations

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

HERE = Path(__file__).resolve().parent


class BuildPyWithMigrations(build_py):
    def run(self) -> None:
        super().run()
        if getattr(self, "editable_mode", False):
            return  # editable installs find migrations/ in the source tree
        src = HERE / "migrations"
        dst = Path(self.build_lib) / "cellsvc" / "_migrations"
        if dst.exists():
            shutil.rmtree(dst)
        shutil.copytree(src, dst, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))


setup(cmdclass={"build_py": BuildPyWithMigrations})
