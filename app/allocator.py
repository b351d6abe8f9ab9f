"""Two malloc arenas for Palpate's processes (glibc), not one per thread.

glibc gives a thread that finds the main arena busy an arena of its own, up to eight per core. The
window, ``record`` and ``stream`` start a recorder thread for every recording, besides the source's
reader and Qt's own threads; measured with ``benchmarks/bench_soak.py --trim`` (the real window, a
recording restarted every 60 s), the heap's resident size after ``malloc_trim(0)`` grew by about
1.8 MB per recording with the default arenas and stayed flat after warm-up with two
(``docs/app.md``, "Soak"): memory freed in one thread's arena and not reusable by the next thread's.
Python's own allocations did not grow (tracemalloc). Two arenas is what ``MALLOC_ARENA_MAX=2`` gives;
a ``MALLOC_ARENA_MAX`` the user set is left as it is. Elsewhere than glibc this does nothing.
"""

from __future__ import annotations

import ctypes
import os
import sys

M_ARENA_MAX = -8  # glibc's malloc.h
ARENAS = 2


def limit_arenas(n: int = ARENAS) -> bool:
    """Ask glibc for at most ``n`` malloc arenas; True if it took it."""
    if not sys.platform.startswith("linux") or "MALLOC_ARENA_MAX" in os.environ:
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):  # not glibc (musl has no mallopt)
        return False
    return bool(mallopt(M_ARENA_MAX, int(n)))
