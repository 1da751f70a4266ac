"""glibc heap settings that keep freed memory in the process instead of returning it to the OS.

Training allocates and frees tensors of 0.1-1 MB hundreds of times per step. glibc serves such
blocks with fresh ``mmap`` pages (or trims the heap top after a free), so every step pays page
faults that zero the same memory again (175k minor faults in one ``learn --lasa Angle``).
Raising the mmap and trim thresholds keeps those blocks on the heap for reuse.
"""

import ctypes
import ctypes.util
import sys

M_TRIM_THRESHOLD = -1     # mallopt parameter numbers (glibc malloc.h)
M_TOP_PAD = -2
M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD_BYTES = 32 * 1024 * 1024   # glibc's largest allowed value on 64-bit: blocks below it come from the heap
TRIM_THRESHOLD_BYTES = 256 * 1024 * 1024  # free heap top kept before trimming
TOP_PAD_BYTES = 16 * 1024 * 1024          # heap grown in steps of this much


def keep_freed_memory() -> bool:
    """Apply the thresholds above (glibc only); True if every setting took effect."""
    if not sys.platform.startswith("linux"):
        return False
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # another C library (musl has no mallopt)
        return False
    settings = ((M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES), (M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES),
                (M_TOP_PAD, TOP_PAD_BYTES))
    return all(mallopt(param, value) == 1 for param, value in settings)
