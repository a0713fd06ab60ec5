"""The few libc calls the nodes and the launcher make through ctypes (Linux; no-ops elsewhere)."""
from __future__ import annotations

import signal
import sys
from typing import Any

_LIBC: Any = None


def _libc() -> Any:
    """glibc, loaded once (OSError where there is none)."""
    global _LIBC
    if _LIBC is None:
        import ctypes

        _LIBC = ctypes.CDLL("libc.so.6", use_errno=True)
    return _LIBC


def release_free_memory() -> bool:
    """Linux/glibc: hand the heap's free pages back to the operating system (``malloc_trim(0)``);
    False where there is no glibc.

    A process that allocates and frees a buffer per message (the recorder) otherwise keeps
    growing its resident set by freed-but-kept pages while its Python heap stays flat
    (``bench/bench_longrun.py`` measures it)."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        _libc().malloc_trim(0)
    except (OSError, AttributeError):
        return False
    return True


def set_timer_slack(seconds: float) -> None:
    """Linux: shorten the calling thread's timer slack (default 50 µs) so sleeps end on time."""
    if sys.platform.startswith("linux"):
        try:
            _libc().prctl(29, max(1, int(seconds * 1e9)))  # PR_SET_TIMERSLACK
        except OSError:
            pass


def parent_death_signal(signum: int = signal.SIGTERM) -> None:
    """Linux: have the kernel send ``signum`` to the calling process when its parent dies
    (``PR_SET_PDEATHSIG``); called in a launched child between fork and exec."""
    if sys.platform.startswith("linux"):
        try:
            _libc().prctl(1, int(signum))  # PR_SET_PDEATHSIG
        except OSError:
            pass
