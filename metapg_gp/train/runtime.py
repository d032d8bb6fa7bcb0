"""CPU runtime settings for the trainers' hot loops (docs/design.md "Threads and performance").

**Threads.** Every library entry point (``evaluate``, both trainers, the CLI) trains on ONE
torch intra-op thread unless asked for more (:func:`torch_threads`, scoped and restored).
OpenMP worker threads spin while they wait for a core: on a 2-core machine with another busy
process, torch's default of 2 threads made a quick evaluation more than 10x slower
(>600 s against 50 s). Parallelism comes from processes (the backends), which measured faster
anyway; ``metapg bench trainer --threads 1 2`` shows the cost of the choice on an idle machine.

Two process-level effects dominate an eager CPU training loop besides the matmuls:

- **Page faults.** PyTorch's CPU allocator is glibc ``malloc``; tensors above glibc's mmap
  threshold (128 KiB, adapted upwards at run time) are fresh ``mmap`` pages, and freed heap
  above the trim threshold goes back to the kernel. An update allocates and frees megabytes of
  activations and gradients, which measured ~700-1000 minor page faults per lockstep update
  (5 seeds) and ~10% of its time. :func:`tune_malloc` raises both thresholds once per process
  (``mallopt``), so freed blocks are reused instead of being faulted in again. It keeps the
  process's peak heap resident and cannot be undone, so it is opt-in (``tune_malloc=True``,
  used by the benchmarks); it is a no-op where glibc is not the C library.
- **Denormals.** Adam's first moment of a dead ReLU unit decays by 0.9 per step into the
  denormal range after ~800 updates; every kernel touching denormals runs many times slower.
  :func:`flush_denormal` sets flush-to-zero / denormals-are-zero for the calling thread
  (values below 1.2e-38 become 0).

**Headless MuJoCo.** :func:`headless` sets ``MUJOCO_GL=disable`` (unless the user set it)
while dm_control may be imported for the first time: it picks its renderer then, and without
it loads and initializes GLFW. The env factory (:mod:`metapg_gp.envs.dmc`) and the training
checkpoint's loader (:mod:`metapg_gp.train.checkpoint`, whose pickles import dm_control by
name) both use it.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import functools
import os
from collections.abc import Iterator

import torch

DEFAULT_THREADS = 1


@contextlib.contextmanager
def torch_threads(n: int | None = DEFAULT_THREADS) -> Iterator[int]:
    """Run the block on ``n`` torch intra-op threads, then restore the previous count.

    Args:
        n: Threads (None: leave torch's setting alone).

    Yields:
        The thread count in effect.
    """
    if n is None:
        yield torch.get_num_threads()
        return
    if n < 1:
        from metapg_gp.errors import ConfigError

        raise ConfigError(f"threads must be at least 1, got {n}")
    prev = torch.get_num_threads()
    if n != prev:
        torch.set_num_threads(n)
    try:
        yield n
    finally:
        if torch.get_num_threads() != prev:
            torch.set_num_threads(prev)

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


@contextlib.contextmanager
def headless() -> Iterator[None]:
    """``MUJOCO_GL=disable`` while dm_control is first imported (it picks its renderer then),
    unless the user set it; the process environment is restored afterwards. Wrap anything
    that may import dm_control first: building a domain (:mod:`metapg_gp.envs.dmc`) and
    unpickling a training checkpoint that holds one (:func:`metapg_gp.train.checkpoint.load`),
    which imports it by name."""
    if "MUJOCO_GL" in os.environ:
        yield
        return
    os.environ["MUJOCO_GL"] = "disable"
    try:
        yield
    finally:
        os.environ.pop("MUJOCO_GL", None)
