"""How this process's C allocator treats freed memory: :func:`keep_freed_memory`.

Every step of jaxfault (a simulated sweep, a frame in the verifier, a dataset shard) makes and
drops numpy temporaries of 0.1-10 MB. glibc's malloc maps blocks that large with ``mmap`` and
hands them back to the kernel when they are freed, or trims its heap when more than a few
megabytes lie free at its top; the next temporary then takes fresh pages, and the kernel
faults and zeroes each of them on first touch. On this project's machine that was 28,000 page
faults in five simulated sweeps, and 40 % of the simulator's time.
"""

from __future__ import annotations

import ctypes
import sys

__all__ = ["keep_freed_memory"]

# mallopt(3) parameters, from glibc's malloc.h.
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
_MMAP_THRESHOLD = 32 * 2**20  # glibc's largest on 64-bit: bigger blocks still go back at once
_TRIM_THRESHOLD = 2**30


def keep_freed_memory() -> bool:
    """Has this process's malloc keep freed blocks of up to 32 MiB, and up to 1 GiB of free
    heap, for reuse instead of returning them to the kernel: what real-time Linux code does
    with ``mallopt`` so that steady work no longer page-faults. Values computed are unchanged;
    the process keeps the memory of its peak working set.

    Every jaxfault command calls it first (and the dataset builder's workers); a program that
    runs the verifier or the simulator in its own process calls it once at start. Returns
    whether the allocator took the setting (False off glibc, where it does nothing).
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    # Setting either turns off glibc's sliding mmap threshold, so both are set, or neither.
    if mallopt(_M_MMAP_THRESHOLD, _MMAP_THRESHOLD) != 1:
        return False
    return mallopt(_M_TRIM_THRESHOLD, _TRIM_THRESHOLD) == 1
