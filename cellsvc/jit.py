"""Compiled kernels: numba's ``njit`` with the project's settings, in one place.

Kernels are cached on disk (``cache=True``: next to the module, or numba's user cache when
that is not writable), so a worker process loads them instead of compiling. ``fastmath``
stays off: results follow IEEE arithmetic, so a kernel and its numpy reference agree to
rounding and planning stays deterministic. Every kernel keeps a numpy reference and a test
that both agree.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

from numba import njit as _njit

F = TypeVar("F", bound=Callable[..., Any])


def njit(fn: F) -> F:
    """``numba.njit(cache=True, nogil=True)``: compiled on first call, then from cache."""
    return _njit(cache=True, nogil=True)(fn)  # type: ignore[no-any-return]
