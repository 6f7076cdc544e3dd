"""The process's memory allocator, set for a campaign's numpy work (issue 16).

``φ`` (:func:`objectives.frame.steady_state_peaks`), the frame fit and the GA polish allocate
and free arrays of 1–20 MB thousands of times per proposal or polish. glibc's malloc serves
such sizes from fresh ``mmap`` pages, or trims the top of its heap back to the system when
they are freed, so every new array's pages fault in (and are zeroed by the kernel) again:
about 30 000 minor page faults per physics proposal and 200 000 per polish of four targets,
about a tenth of their wall time (benchmarks/results/speed_history.md). :func:`keep_freed_memory`
keeps freed memory in the process for reuse instead. The numbers computed do not change, only where
their arrays live; a campaign's memory stays at its peak instead of shrinking between calls
(tens of MB).
"""

from __future__ import annotations

import ctypes

# glibc's <malloc.h> parameters for mallopt().
M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
# Blocks up to this size come from the heap, not from mmap: glibc's largest allowed value
# (HEAP_MAX_SIZE / 2 on 64-bit), above φ's largest arrays (objectives.frame.CHUNK_ROWS rows of
# spectra, ≈ 16 MB).
MMAP_THRESHOLD_BYTES = 32 * 1024 * 1024
# Ours: the heap is given back to the system only when this much at its top is free.
TRIM_THRESHOLD_BYTES = 512 * 1024 * 1024


def keep_freed_memory() -> bool:
    """Have the C allocator keep freed blocks for reuse rather than return them to the system.

    Returns
    -------
    bool
        Whether it took the settings: True with glibc (Linux); False where the C library has no
        ``mallopt`` (macOS) or ignores it (musl), which then keeps its own behaviour.
    """
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    return bool(mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)) and bool(
        mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES))
