"""CPU runtime settings for the trainers' hot loops (DESIGN.md "Performance notes").

Two process-level effects dominate an eager CPU training loop besides the matmuls:

- **Page faults.** PyTorch's CPU allocator is glibc ``malloc``; tensors above glibc's mmap
  threshold (128 KiB, adapted upwards at run time) are fresh ``mmap`` pages, and freed heap
  above the trim threshold goes back to the kernel. An update allocates and frees megabytes of
  activations and gradients, which measured ~700-1000 minor page faults per lockstep update
  (5 seeds) and ~10% of its time. :func:`tune_malloc` raises both thresholds once per process
  (``mallopt``), so freed blocks are reused instead of being faulted in again. It keeps the
  process's peak heap resident; it is a no-op where glibc is not the C library.
- **Denormals.** Adam's first moment of a dead ReLU unit decays by 0.9 per step into the
  denormal range after ~800 updates; every kernel touching denormals runs many times slower.
  :func:`flush_denormal` sets flush-to-zero / denormals-are-zero for the calling thread
  (values below 1.2e-38 become 0).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools

import torch

_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
_MMAP_THRESHOLD = 32 << 20  # glibc's maximum
_TRIM_THRESHOLD = 1 << 30


@functools.cache
def tune_malloc() -> bool:
    """Raise glibc's mmap and trim thresholds (once per process); True if applied."""
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    return bool(mallopt(_M_MMAP_THRESHOLD, _MMAP_THRESHOLD)) and bool(
        mallopt(_M_TRIM_THRESHOLD, _TRIM_THRESHOLD))


def flush_denormal(on: bool = True) -> bool:
    """Flush denormals to zero in the calling thread (``torch.set_flush_denormal``)."""
    return bool(torch.set_flush_denormal(on))
