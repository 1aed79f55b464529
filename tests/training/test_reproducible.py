"""Deterministic training kernels: the sums that threads would do in any order, in a fixed one."""

from __future__ import annotations

import pytest
import torch

from poleimage.training.reproducible import reproducible


def _sums() -> tuple[float, ...]:
    # what the backward pass of indexing does: many values added into few places, on two threads
    g = torch.Generator().manual_seed(0)
    idx, v = torch.randint(0, 4, (1_000_000,), generator=g), torch.randn(1_000_000, generator=g)
    x = torch.zeros(4)
    x.index_put_((idx,), v, accumulate=True)
    return tuple(x.tolist())


def test_reproducible_sums_in_a_fixed_order_and_restores_the_setting() -> None:
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        assert not torch.are_deterministic_algorithms_enabled()
        assert len({reproducible(_sums)() for _ in range(8)}) == 1
        assert not torch.are_deterministic_algorithms_enabled()
    finally:
        torch.set_num_threads(threads)


def test_reproducible_restores_the_setting_when_training_fails() -> None:
    @reproducible
    def fails() -> None:
        assert torch.are_deterministic_algorithms_enabled()
        raise ValueError("boom")

    with pytest.raises(ValueError, match="boom"):
        fails()
    assert not torch.are_deterministic_algorithms_enabled()
