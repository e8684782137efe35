#!/usr/bin/env bash
# Build the wheel and run it the way a production host does: a FRESH venv with only the
# wheel installed (no source tree on sys.path, cwd outside the checkout), then
#   cellsvc db upgrade && cellsvc demo
# The wheel's own contents (package, Alembic scripts as package data, entry point) are what
# is tested. Its third-party dependencies are not downloaded again: the fresh venv sees the
# already-installed ones of .venv through a .pth file (offline, fast); dependency resolution
# itself is what `make install` exercises.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
DEV=${DEV_VENV:-$ROOT/.venv}
T0=$(date +%s)
WORK=$(mktemp -d /tmp/cellsvc-wheel.XXXXXX)
trap 'rm -rf "$WORK"' EXIT

# --no-build-isolation: the build backend (setuptools>=77, a dev extra) is already in .venv
"$DEV/bin/pip" wheel . --no-deps --no-build-isolation -q -w "$WORK/wheels"
WHL=$(ls "$WORK"/wheels/cellsvc-*.whl)
python3 -m venv --without-pip "$WORK/venv"
"$DEV/bin/pip" --python "$WORK/venv/bin/python" install -q --no-deps --no-index "$WHL"
DEV_SITE=$("$DEV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
NEW_SITE=$("$WORK/venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
# The deps' directory, plus what their own .pth files do (cmeel puts pinocchio in a prefix),
# but NOT .venv's editable-install hook of cellsvc: cellsvc must come from the wheel.
{
  echo "$DEV_SITE"
  for f in "$DEV_SITE"/*.pth; do
    case "$(basename "$f")" in __editable__*|distutils-precedence.pth) continue;; esac
    cat "$f"; echo
  done
} > "$NEW_SITE/zz-cellsvc-deps.pth"

cd "$WORK"  # nowhere near the source tree
WHERE=$("$WORK/venv/bin/python" -c 'import cellsvc, cellsvc.store.migrate as m; print(cellsvc.__file__); print(m.migrations_dir())')
echo "$WHERE"
case "$WHERE" in
  *"$ROOT"*) echo "wheel-smoke: FAIL: cellsvc or its migrations came from the source tree" >&2; exit 1;;
esac
DB="sqlite:///$WORK/prod.db"
"$WORK/venv/bin/cellsvc" db upgrade --db "$DB"
"$WORK/venv/bin/cellsvc" db current --db "$DB"
"$WORK/venv/bin/cellsvc" demo --out "$WORK/demo-out" > "$WORK/demo.log" 2>&1 || {
  tail -30 "$WORK/demo.log"; echo "wheel-smoke: FAIL: cellsvc demo" >&2; exit 1; }
tail -4 "$WORK/demo.log"
echo "wheel-smoke: OK in $(( $(date +%s) - T0 )) s (wheel $(basename "$WHL"))"
