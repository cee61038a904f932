"""`torch_threads(n)`: run a block with n torch intra-op threads and restore the caller's count.

Small networks on a shared 2-core machine lose more to thread contention than they gain, so
stages pick their own count; restoring it keeps one stage's choice from leaking into the next.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch


@contextlib.contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """Set `torch.set_num_threads(n)` for the block; the previous count is restored after it."""
    if n < 1:
        raise ValueError(f"torch_threads: n must be >= 1, got {n}")
    previous = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(previous)
