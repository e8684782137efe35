"""Mesh uploads with bounded API memory.

The multipart parser has already spooled the file to disk (Starlette, 1 MB in memory).
:func:`spool` copies it in 1 MB pieces to a named temporary file, hashing and counting as
it goes and reading the face count from the format's own header (binary STL's count, PLY's
``element face``, OBJ/ASCII-STL face lines) so an over-limit mesh is refused before anything
parses it. :func:`check` parses: small files in the API process (cheap), larger ones in a
child process under an address-space cap (``cellsvc.api.meshcheck``, one at a time per API
process). Storage writes the file in chunks (``repo.put_artifact_file``). The API process
so never holds a parsed mesh nor the whole body: its peak is bounded by a few chunks.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import re
import struct
import subprocess
import sys
import tempfile
import threading
from dataclasses import dataclass
from typing import Any, BinaryIO

from cellsvc.errors import InvalidInput
from cellsvc.settings import Settings

log = logging.getLogger("cellsvc.api")
PIECE = 1 << 20
_CHECK_SLOT = threading.Semaphore(1)  # one child check per API process at a time
_PLY_FACES = re.compile(rb"element\s+face\s+(\d+)")


@dataclass
class Spooled:
    path: str
    sha256: str
    size: int
    faces_declared: int | None  # from the header / face lines; None: the format has none

    def open(self) -> BinaryIO:
        return open(self.path, "rb")

    def remove(self) -> None:
        try:
            os.unlink(self.path)
        except OSError:
            pass


def _stl_binary_faces(head: bytes, size: int) -> int | None:
    if len(head) < 84:
        return None
    n = struct.unpack_from("<I", head, 80)[0]
    return int(n) if 84 + 50 * n == size else None


def spool(src: BinaryIO, ext: str) -> Spooled:
    """Copy ``src`` to a temporary file (hash, size, declared face count)."""
    fd, path = tempfile.mkstemp(prefix="cellsvc-upload-", suffix=f".{ext}")
    h = hashlib.sha256()
    size, head, lines, tail = 0, b"", 0, b""
    needle = b"endfacet" if ext == "stl" else b"\nf "
    try:
        with os.fdopen(fd, "wb") as out:
            src.seek(0)
            while piece := src.read(PIECE):
                h.update(piece)
                out.write(piece)
                if len(head) < 4096:
                    head += piece[:4096 - len(head)]
                if ext in ("stl", "obj"):
                    buf = tail + piece
                    lines += buf.count(needle)
                    tail = buf[-(len(needle) - 1):]
                size += len(piece)
    except BaseException:
        os.unlink(path)
        raise
    faces: int | None = None
    if ext == "stl":
        faces = _stl_binary_faces(head, size)
        if faces is None and head.lstrip().startswith(b"solid"):
            faces = lines
    elif ext == "obj":
        faces = lines + (1 if head.startswith(b"f ") else 0)
    elif ext == "ply":
        m = _PLY_FACES.search(head)
        faces = int(m.group(1)) if m else None
    return Spooled(path, h.hexdigest(), size, faces)


def check_face_count(sp: Spooled, max_faces: int) -> None:
    if sp.faces_declared is not None and sp.faces_declared > max_faces:
        raise InvalidInput(f"mesh has {sp.faces_declared} faces (from its header); the limit "
                           f"is {max_faces}", field="file")


def check(sp: Spooled, file_type: str, units: str, settings: Settings,
          chordal_tolerance_mm: float = 0.05, step_out: str | None = None
          ) -> dict[str, Any]:
    """The worker's own mesh check (``geometry.mesh.check_upload``) of a spooled upload;
    stats, or InvalidInput naming ``file``/``units``/``chordal_tolerance_mm``. STEP is
    tessellated (in the child) into ``step_out`` (binary STL, metres)."""
    from cellsvc.geometry.mesh import MAX_FACES

    check_face_count(sp, MAX_FACES)
    is_step = file_type in ("step", "stp")
    if sp.size <= settings.upload_inprocess_bytes and not is_step:
        from cellsvc.geometry.mesh import check_upload

        with sp.open() as f:
            return check_upload(f.read(), file_type, units)
    cap = settings.upload_check_memory_mb << 20
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1",
           "MKL_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "cellsvc.api.meshcheck", str(cap), sp.path, file_type, units,
           repr(float(chordal_tolerance_mm)), step_out or ""]
    with _CHECK_SLOT:
        try:
            r = subprocess.run(cmd, capture_output=True, timeout=settings.upload_check_timeout_s,
                               env=env, check=False)
        except subprocess.TimeoutExpired:
            raise InvalidInput(f"the mesh check took longer than "
                               f"{settings.upload_check_timeout_s:g} s; decimate the mesh",
                               field="file") from None
    try:
        out = json.loads(r.stdout.decode().strip().splitlines()[-1])
    except (ValueError, IndexError):
        log.warning("mesh check child failed (exit %s): %s", r.returncode,
                    r.stderr.decode(errors="replace")[-2000:])
        raise InvalidInput("cannot read mesh (the check failed)", field="file") from None
    if not out.get("ok"):
        raise InvalidInput(str(out.get("message")), field=str(out.get("field") or "file"))
    return out["stats"]  # type: ignore[no-any-return]
