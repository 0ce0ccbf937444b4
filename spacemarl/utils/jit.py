"""numba.njit with an on-disk cache where numba can write one, and without it elsewhere.

numba picks a cache directory when a ``cache=True`` function is decorated (NUMBA_CACHE_DIR,
the ``__pycache__`` beside the source, the user cache folder, ...) and raises RuntimeError
("cannot cache function ...: no locator available") where none is writable: a read-only
install with no writable home and no NUMBA_CACHE_DIR. There the kernels are compiled in each
process instead.
"""

from __future__ import annotations

from typing import Any, Callable, TypeVar

import numba

__all__ = ["njit_cached"]

F = TypeVar("F", bound=Callable[..., Any])

_NO_LOCATOR = "no locator available"


def njit_cached(**options: Any) -> Callable[[F], F]:
    """Decorator: ``numba.njit(cache=True, **options)``, or ``cache=False`` where numba finds
    no writable cache location. Other errors propagate."""
    if "cache" in options:
        raise ValueError("njit_cached sets cache itself; pass only the other njit options, "
                         f"got cache={options['cache']!r}")

    def decorate(func: F) -> F:
        try:
            return numba.njit(cache=True, **options)(func)
        except RuntimeError as e:
            if _NO_LOCATOR not in str(e):
                raise
            return numba.njit(cache=False, **options)(func)

    return decorate
