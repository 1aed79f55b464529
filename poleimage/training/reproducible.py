"""Training that gives the same weights bit for bit, run after run.

Seeds and a fixed thread count are not enough on the CPU: the backward pass of indexing (every return
reading its pixel's logits) sums gradients in the order the threads finish, and two runs of the same
training drifted apart in the fourth digit of the loss. PyTorch's deterministic algorithms sum in a fixed
order; the trainers switch them on for as long as they run.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import ParamSpec, TypeVar

import torch

P = ParamSpec("P")
R = TypeVar("R")


def reproducible(fn: Callable[P, R]) -> Callable[P, R]:
    """Run ``fn`` with PyTorch's deterministic algorithms on, as they were set before afterwards."""

    @functools.wraps(fn)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
        before = torch.are_deterministic_algorithms_enabled()
        torch.use_deterministic_algorithms(True)
        try:
            return fn(*args, **kwargs)
        finally:
            torch.use_deterministic_algorithms(before)

    return wrapper
