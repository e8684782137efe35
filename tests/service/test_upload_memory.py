"""Issue 29, finding 2: an upload's memory is bounded in the API process, whatever the body.
Measured on a real ``cellsvc serve`` process (kernel high-water mark, tests/service/
uploadmem.py): a 95 MB upload peaks < 300 MB above the idle process; a binary STL whose
header declares more faces than the limit is refused from the header, before parsing;
a mesh whose check needs more memory than the child's cap is a 422, not a dead API."""

from __future__ import annotations

import hashlib
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from tests.service.uploadmem import Server, comment_obj, header_only_stl, serve

MB = 1 << 20
LIMIT = 300 * MB


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    # one server for the module (its start dominates); uploads need no job handlers
    tmp = tmp_path_factory.mktemp("uploadmem")
    with serve(f"sqlite:///{tmp / 'cellsvc.db'}", tmp, CELLSVC_MAX_UPLOAD_BYTES="110000000",
               CELLSVC_LOAD_APP_HANDLERS="false") as s:
        yield s


def test_95_mb_upload_peaks_under_300_mb_above_idle(server: Server, tmp_path: Path) -> None:
    path = comment_obj(tmp_path / "big.obj", 95)
    r, peak, _ = server.peak_above_idle(path)
    assert r.status_code == 201, r.text
    assert r.json()["body"]["bytes"] == path.stat().st_size
    assert peak < LIMIT, f"peak {peak / MB:.0f} MB above idle"
    # stored whole (chunked) and downloadable byte for byte
    sha = r.json()["body"]["artifact"]
    with httpx.stream("GET", f"{server.base}/v1/artifacts/{sha}", headers=server.headers,
                      timeout=120) as d:
        h = hashlib.sha256()
        for piece in d.iter_bytes():
            h.update(piece)
    assert h.hexdigest() == sha


def test_face_count_over_the_limit_refused_from_the_header(server: Server,
                                                           tmp_path: Path) -> None:
    path = header_only_stl(tmp_path / "huge.stl", 2_000_001)  # 100 MB, limit 2 M faces
    r, peak, seconds = server.peak_above_idle(path)
    assert r.status_code == 422, r.text
    assert r.json()["field"] == "file" and "2000001 faces" in r.json()["detail"]
    assert peak < LIMIT, f"peak {peak / MB:.0f} MB above idle"
    assert seconds < 20, f"refused only after {seconds:.1f} s"
