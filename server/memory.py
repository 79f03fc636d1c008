"""The process's native heap over a study day: fewer malloc arenas, and free pages given back.

Participants come and go all day; what their sessions allocated is freed, but glibc keeps the freed pages inside
its heaps, and RSS only grows. Both calls are glibc's (``mallopt``, ``malloc_trim``); elsewhere they do nothing.
"""

from __future__ import annotations

import contextlib
import ctypes

M_ARENA_MAX = -8
"""glibc's ``mallopt`` parameter for the number of malloc arenas."""
MALLOC_ARENAS = 2
"""glibc gives every thread that allocates its own arena, up to 8 per core: the clock, viser's loop, the writer,
the HTTP loop and the thread pool each fragment their own. Two arenas keep the free pages in two heaps, where
``trim_memory`` can return them."""


def _libc(name: str, *args: int) -> None:
    with contextlib.suppress(OSError, AttributeError):  # not glibc (musl, macOS): nothing to tune
        getattr(ctypes.CDLL("libc.so.6"), name)(*args)


def limit_arenas() -> None:
    """At start-up, before the serving threads allocate: at most ``MALLOC_ARENAS`` arenas."""
    _libc("mallopt", M_ARENA_MAX, MALLOC_ARENAS)


def trim_memory() -> None:
    """Give the free pages inside the malloc heaps back to the system (after idle sessions were let go)."""
    _libc("malloc_trim", 0)
