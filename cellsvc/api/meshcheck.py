"""The mesh check of an upload, run in a child process under an address-space cap.

``python -m cellsvc.api.meshcheck CAP_BYTES IN_PATH FILE_TYPE UNITS CHORDAL_MM OUT_PATH``
caps its own address space (``RLIMIT_AS``) before importing numpy or trimesh, checks the
file with the worker's own loader (``geometry.mesh.check_upload``; STEP is tessellated
first and the STL written to ``OUT_PATH``) and prints one JSON line: ``{"ok": true,
"stats": ...}`` or ``{"ok": false, "message", "field"}``. Running out of the cap is an
answer (``MemoryError`` → "needs more memory than ..."), not a dead API process.
"""

from __future__ import annotations

import json
import resource
import sys
from typing import Any


def _check(in_path: str, file_type: str, units: str, chordal_mm: float, out_path: str
           ) -> dict[str, Any]:
    from cellsvc.errors import InvalidInput
    from cellsvc.geometry.mesh import check_upload, step_to_mesh

    try:
        with open(in_path, "rb") as f:
            data = f.read()
        if file_type in ("step", "stp"):
            try:
                mesh = step_to_mesh(data, chordal_mm)
            except InvalidInput as exc:
                return {"ok": False, "message": exc.message,
                        "field": "chordal_tolerance_mm" if exc.field == "chordal_tolerance_mm"
                        else "file"}
            del data
            stl = mesh.export(file_type="stl")
            with open(out_path, "wb") as f:
                f.write(stl)
            return {"ok": True, "stats": check_upload(stl, "stl", "m")}
        return {"ok": True, "stats": check_upload(data, file_type, units)}
    except InvalidInput as exc:
        if "MemoryError" in exc.message:  # the loader wraps what it could not allocate
            raise MemoryError from None
        return {"ok": False, "message": exc.message, "field": exc.field or "file"}


def main(argv: list[str]) -> int:
    cap, in_path, file_type, units, chordal, out_path = argv
    resource.setrlimit(resource.RLIMIT_AS, (int(cap), int(cap)))
    try:
        out = _check(in_path, file_type, units, float(chordal), out_path)
    except MemoryError:
        out = {"ok": False, "field": "file", "memory": True,
               "message": f"the mesh needs more than {int(cap) >> 20} MiB to check; "
                          "decimate it (fewer faces) or raise CELLSVC_UPLOAD_CHECK_MEMORY_MB"}
    sys.stdout.write(json.dumps(out) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
