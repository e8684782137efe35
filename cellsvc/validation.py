"""Input checks shared by the API (at upload/creation) and the core (models, loaders), so the
API accepts exactly what a worker can run: one function per hostile-input class.

- text: no NUL or other control characters in names and filters (PostgreSQL cannot store
  NUL in text; CR/LF break headers and logs);
- JSON documents (job payloads, resource bodies): no NUL in any string or key, every float
  finite and within ``MAX_ABS_FLOAT`` (1e308 passes ``isfinite`` but overflows the first
  product), every int within 64 bits, bounded nesting;
- physical limits: joint speeds/accelerations/jerks and TCP speeds positive, finite and
  below generous physical bounds (``MAX_*``);
- XML (URDF, SVG): no entity declarations and no DOCTYPE internal subset (the XXE and
  billion-laughs vectors; a plain ``<!DOCTYPE svg PUBLIC ...>`` as editors write it is
  fine), then parsed by defusedxml with entity resolution and external loads off;
- meshes: :func:`cellsvc.geometry.mesh.check_upload` runs the worker's own loader
  (``load_mesh``: face cap, NaN vertices, index range) at upload, with the same limits.

This module imports nothing of cellsvc but ``errors``: models, geometry, kinematics and the
API all use it (no import cycle).
"""

from __future__ import annotations

import math
import re
from typing import Annotated, Any

from pydantic import AfterValidator, StringConstraints

from cellsvc.errors import InvalidInput

# Bounds of "physically plausible" values. Generous: they exist to keep inf-like numbers
# (1e308) out of the arithmetic, not to second-guess a robot's data sheet.
MAX_ABS_FLOAT = 1e9
MAX_INT = 2**63 - 1
MAX_DEPTH = 32
MAX_JOINT_SPEED = 100.0  # rad/s or m/s (KUKA arms: < 10 rad/s)
MAX_JOINT_ACCEL = 1e4  # rad/s^2
MAX_JOINT_JERK = 1e6  # rad/s^3
MAX_TCP_SPEED = 10.0  # m/s
# PostgreSQL INTEGER: versions, limits and counts in query strings must fit it.
MAX_INT32 = 2**31 - 1

CONTROL_CHARS = re.compile(r"[\x00-\x1f\x7f]")
_CONTROL = CONTROL_CHARS
# An entity declaration anywhere, or a DOCTYPE with an internal subset ("[ ... ]").
_ENTITY_DECL = re.compile(r"<!\s*ENTITY|<!\s*DOCTYPE[^>\[]*\[", re.IGNORECASE)


def check_text(value: str, field: str) -> str:
    """A name or filter value: no control characters (NUL, CR, LF, ...)."""
    m = _CONTROL.search(value)
    if m:
        raise InvalidInput(f"{field} contains a control character (0x{ord(m.group()):02x}) "
                           f"at position {m.start()}", field=field)
    return value


# The same rule as a regular expression: in the OpenAPI document (clients and fuzzers see
# it) and for path/query parameters.
# No control characters, no bidirectional overrides/isolates/marks (a name that displays
# as "gnp.stl" but is "lts.png": Trojan-Source style spoofing in lists and downloads).
SAFE_TEXT_PATTERN = r"^[^\x00-\x1f\x7f\u061c\u200e\u200f\u202a-\u202e\u2066-\u2069]*$"
# pydantic field type for names: the error names the field like any other validation error.
SafeText = Annotated[str, StringConstraints(pattern=SAFE_TEXT_PATTERN)]


def check_json(obj: Any, field: str, _depth: int = 0) -> None:
    """A JSON document: bounded depth, no NUL in strings/keys, bounded finite numbers."""
    if _depth > MAX_DEPTH:
        raise InvalidInput(f"{field}: nested deeper than {MAX_DEPTH} levels", field=field)
    if isinstance(obj, bool) or obj is None:
        return
    if isinstance(obj, str):
        if "\x00" in obj:
            raise InvalidInput(f"{field}: string contains a NUL character", field=field)
    elif isinstance(obj, int):
        if abs(obj) > MAX_INT:
            raise InvalidInput(f"{field}: integer out of the 64-bit range", field=field)
    elif isinstance(obj, float):
        if not math.isfinite(obj) or abs(obj) > MAX_ABS_FLOAT:
            raise InvalidInput(f"{field}: {obj!r} is not a finite number of magnitude <= "
                               f"{MAX_ABS_FLOAT:g}", field=field)
    elif isinstance(obj, dict):
        for k, v in obj.items():
            if "\x00" in str(k):
                raise InvalidInput(f"{field}: key contains a NUL character", field=field)
            check_json(v, f"{field}.{k}", _depth + 1)
    elif isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj):
            check_json(v, f"{field}[{i}]", _depth + 1)


def check_bounded(values: Any, name: str, upper: float) -> None:
    """Positive, finite, at most ``upper`` (raises ValueError: for pydantic validators)."""
    import numpy as np

    a = np.asarray(values, dtype=float)
    if not np.all(np.isfinite(a)) or not np.all(a > 0) or not np.all(a <= upper):
        raise ValueError(f"{name} must be positive, finite and <= {upper:g}")


def check_xml(text: str, field: str) -> Any:
    """Parse URDF/SVG text safely; returns the ElementTree root.

    Entity declarations and DOCTYPE internal subsets are refused outright (they are how
    XXE and entity-expansion bombs work; neither URDF nor SVG needs them); defusedxml then
    parses with entities and external references forbidden, as a second line.
    """
    from xml.etree.ElementTree import ParseError

    import defusedxml.ElementTree as DET
    from defusedxml import DefusedXmlException

    if _ENTITY_DECL.search(text):
        raise InvalidInput(f"{field}: XML with entity declarations (DOCTYPE internal subset) "
                           "is refused", field=field)
    try:
        return DET.fromstring(text, forbid_dtd=False, forbid_entities=True,
                              forbid_external=True)
    except DefusedXmlException as exc:
        raise InvalidInput(f"{field}: unsafe XML refused ({type(exc).__name__})",
                           field=field) from None
    except ParseError as exc:
        raise InvalidInput(f"{field}: not well-formed XML: {exc}", field=field) from None


def _xml_ok(v: str) -> str:
    try:
        check_xml(v, "xml")
    except InvalidInput as exc:
        raise ValueError(exc.message.removeprefix("xml: ")) from None
    return v


# pydantic field type for XML text (URDF, SVG).
XmlText = Annotated[str, AfterValidator(_xml_ok)]

