"""Keep freed heap memory inside the process (glibc's malloc), so that large tensors reuse their pages.

With glibc's defaults an allocation above ``M_MMAP_THRESHOLD`` (128 KiB, adapting up to 32 MiB) gets a
mapping of its own that is unmapped when freed, and the heap's top is handed back past
``M_TRIM_THRESHOLD``. A forward of the paper config on the CPU then touches about 0.5 GB of fresh pages,
each a page fault in which the kernel zeroes the page: on this project's 2-core AMD EPYC host 137 000 faults
a forward and 0.3 s of its 1.0 s (docs/model.md, "Memory allocator"). ``keep_freed_memory`` turns mappings
off (``M_MMAP_MAX = 0``: requests come from the heap; glibc still maps memory where the heap cannot grow) and
trimming off (``M_TRIM_THRESHOLD`` at its largest), so the next forward reuses the pages the last one freed.
The price is that the process's resident size stays at its peak.

The ``lfp`` console script calls it first thing (``LFP_KEEP_FREED_MEMORY=0`` turns it off), and the closed
loop's spawned workers repeat it where their parent had it (``freed_memory_kept``). A Python program
that runs LFP in a loop can call it itself, or preload jemalloc or tcmalloc as PyTorch's CPU tuning guide
suggests. Other C libraries (musl, macOS, Windows) are left alone.
"""

from __future__ import annotations

import ctypes
import os
import platform

__all__ = [
    "M_MMAP_MAX",
    "M_TRIM_THRESHOLD",
    "OPT_OUT_ENV",
    "allocator_setting",
    "freed_memory_kept",
    "keep_freed_memory",
]

M_TRIM_THRESHOLD = -1  # glibc's mallopt parameters (malloc.h)
M_MMAP_MAX = -4
OPT_OUT_ENV = "LFP_KEEP_FREED_MEMORY"  # "0": leave malloc's defaults
_LARGEST_INT = 2**31 - 1  # mallopt takes an int
_kept = False  # whether keep_freed_memory succeeded in this process


def keep_freed_memory() -> bool:
    """Set glibc's malloc to keep freed memory for reuse; True when it was set (glibc, not opted out)."""
    if os.environ.get(OPT_OUT_ENV, "1").strip() == "0" or platform.libc_ver()[0] != "glibc":
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt  # the process's own C library
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    global _kept
    _kept = bool(mallopt(M_MMAP_MAX, 0)) and bool(mallopt(M_TRIM_THRESHOLD, _LARGEST_INT))
    return _kept


def freed_memory_kept() -> bool:
    """Whether ``keep_freed_memory`` took effect in this process (spawned workers ask so as to do the same)."""
    return _kept


def allocator_setting() -> str:
    """What this process's malloc does with freed memory, for benchmark reports."""
    libc = "-".join(part for part in platform.libc_ver() if part) or "unknown C library"
    return f"{libc}, freed memory kept (keep_freed_memory)" if _kept else f"{libc}, defaults"
