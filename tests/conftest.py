"""Suite-wide settings for every test process and the processes the tests start."""

from __future__ import annotations

import os

# `cellsvc serve` / `worker` / `demo` warm every kernel up at start (issue 25); the suite's
# many short-lived processes compile on first use instead (the warm-up has its own test in
# tests/deploy/test_deploy_files.py), so a fresh clone's first worker does not spend minutes
# compiling before the job a test waits for.
os.environ.setdefault("CELLSVC_WARM_UP", "0")
