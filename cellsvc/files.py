"""Who may read local files: the library and the CLI (a local user) may; the service (API
requests, worker jobs) may not.

A tenant's input names resources stored in its workspace or the built-in library, never a
path on the API or worker host. Every place that would open a file named by input (a cell's
``robot`` path, a pattern or poses file, a mesh path, a URDF mesh reference) asks
:func:`check_local_file` first; the service runs requests and jobs inside
:func:`no_local_files`. A context variable (not a process flag): the tests run the library
and an in-process service side by side, and each request/job thread gets its own context.
Leaf module (no cellsvc imports but the errors).
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar

from cellsvc.errors import InvalidInput

_LOCAL_FILES: ContextVar[bool] = ContextVar("cellsvc_local_files", default=True)

HINT = ("the service reads no files of its host: upload the content as a resource "
        "(POST /v1/robots, /v1/workpieces, ...) or inline it, or use a built-in robot")


def local_files_allowed() -> bool:
    return _LOCAL_FILES.get()


@contextmanager
def no_local_files() -> Iterator[None]:
    """Inside: input naming a local file is refused (InvalidInput)."""
    token = _LOCAL_FILES.set(False)
    try:
        yield
    finally:
        _LOCAL_FILES.reset(token)


def deny_local_files() -> None:
    """For the current context and those copied from it (an API request's task)."""
    _LOCAL_FILES.set(False)


def check_local_file(field: str, what: str = "a file path") -> None:
    """Raise InvalidInput naming ``field`` unless local files may be read here. The
    message never repeats the path (nor, of course, the file's content)."""
    if not _LOCAL_FILES.get():
        raise InvalidInput(f"{field}: {what} is not accepted here; {HINT}", field=field)


# <mesh filename="..."> (and any other filename= attribute) in URDF text.
_URDF_FILE_REF = re.compile(r"""\bfilename\s*=\s*["']([^"']*)["']""")


def urdf_file_references(urdf: str) -> list[str]:
    """The file references (``package://``, ``file://``, paths) a URDF names."""
    return _URDF_FILE_REF.findall(urdf)
