"""Artifact file names: one pure function for every name that may become a file path or an
HTTP header (``Content-Disposition``), wherever an artifact is stored.

User text reaches artifact names (a pipeline ``name`` of ``"../../etc/x"`` gave
``../../etc/x_plan.json``; a CRLF made the download's header invalid). ``safe_name`` keeps
one path component of printable characters: no directory parts, no control characters, no
leading dots, bounded length, extension kept. It is idempotent, so calling it again on an
already-safe name (store after API) changes nothing.
"""

from __future__ import annotations

import re
import unicodedata

MAX_NAME = 200  # the artifact_links.name column is 255; leave room for "_2" de-duplication
_UNSAFE = re.compile(r'[\x00-\x1f\x7f/\\:*?"<>|]+')
_RESERVED = {"", ".", ".."}


def safe_name(name: str, default: str = "artifact") -> str:
    """``name`` reduced to a safe single file name (see module doc)."""
    s = unicodedata.normalize("NFC", str(name))
    # Unicode line/paragraph separators and other "C*" categories (format, private use,
    # unassigned) are as bad as ASCII controls in headers and terminals.
    s = "".join(ch if unicodedata.category(ch)[0] != "C" else "_" for ch in s)
    s = _UNSAFE.sub("_", s)
    s = re.sub(r"_+", "_", s).strip(" ._")
    if s in _RESERVED:
        s = default
    if len(s) > MAX_NAME:
        stem, dot, ext = s.rpartition(".")
        if dot and 0 < len(ext) <= 16:
            s = stem[: MAX_NAME - len(ext) - 1].rstrip(" ._") + "." + ext
        else:
            s = s[:MAX_NAME].rstrip(" ._")
    return s or default
