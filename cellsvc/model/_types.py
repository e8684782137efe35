"""Pydantic field types shared by the schemas: 4x4 transforms and numpy arrays.

Transforms travel as nested lists in JSON and are numpy arrays in Python; validation
(orthonormal rotation, finite numbers) happens once, here.
"""

from __future__ import annotations

from typing import Annotated, Any

import numpy as np
from pydantic import PlainSerializer, PlainValidator, WithJsonSchema

from cellsvc.errors import InvalidInput
from cellsvc.transforms import check_transform, check_transforms


def _numbers(v: Any, depth: int) -> Any:
    """``v`` as nested lists of real numbers, exactly as the JSON schema says: numpy would
    also take "1.5", True or a dict (TypeError: a 500 instead of a 422)."""
    if depth == 0:
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
            raise ValueError(f"expected a number, got {type(v).__name__}")
        return v
    if isinstance(v, np.ndarray):
        if v.ndim != depth or not np.issubdtype(v.dtype, np.number):
            raise ValueError(f"expected a {depth}-D array of numbers")
        return v
    if not isinstance(v, (list, tuple)):
        raise ValueError(f"expected a list (nesting depth {depth}), got {type(v).__name__}")
    return [_numbers(x, depth - 1) for x in v]


def _to_transform(v: Any) -> np.ndarray:
    if v is None:
        return np.eye(4)
    v = _numbers(v, 2)
    try:
        return check_transform(v, field="transform")
    except InvalidInput as exc:
        # pydantic turns ValueError into a validation error that names the field.
        raise ValueError(exc.message.removeprefix("transform: ")) from exc


def _to_transforms(v: Any) -> np.ndarray:
    v = _numbers(v, 3)
    try:
        return check_transforms(v, field="poses")
    except InvalidInput as exc:
        raise ValueError(exc.message) from exc


def _to_vector(v: Any) -> np.ndarray:
    a = np.asarray(_numbers(v, 1), dtype=float)
    if a.ndim != 1:
        raise ValueError(f"expected a 1-D list of numbers, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError("contains NaN or infinity")
    return a


def _ser(a: np.ndarray) -> Any:
    return np.asarray(a).tolist()


Transform = Annotated[
    np.ndarray,
    PlainValidator(_to_transform),
    PlainSerializer(_ser, return_type=list),
    WithJsonSchema(
        {
            "anyOf": [
                {
                    "type": "array",
                    "items": {"type": "array", "items": {"type": "number"}, "minItems": 4,
                              "maxItems": 4},
                    "minItems": 4,
                    "maxItems": 4,
                },
                {"type": "null"},  # accepted by _to_transform: the identity
            ],
            "description": "4x4 homogeneous transform, metres; rotation orthonormal; null "
                           "is the identity",
        }
    ),
]

TransformStack = Annotated[
    np.ndarray,
    PlainValidator(_to_transforms),
    PlainSerializer(_ser, return_type=list),
    WithJsonSchema(
        {
            "type": "array",
            "description": "list of 4x4 homogeneous transforms, metres",
            "items": {"type": "array", "items": {"type": "array", "items": {"type": "number"}}},
        }
    ),
]

Vector = Annotated[
    np.ndarray,
    PlainValidator(_to_vector),
    PlainSerializer(_ser, return_type=list),
    WithJsonSchema({"type": "array", "items": {"type": "number"}}),
]
