"""RangeSegNet: where each return reads its logits, and the two ways of reading them agree."""

from __future__ import annotations

import numpy as np
import torch

from poleimage.segmentation.model import ROUGH_SCALE, RangeSegNet, SegmenterConfig, argmax_classes, roughness


def test_slots_by_hand() -> None:
    net = RangeSegNet(SegmenterConfig(stem=(2, 4), channels=(4, 8)))
    # (B, H, W) = (2, 4, 8): cells of 2 x 4 pixels, a 2 x 2 grid per image, 2 * 4 * 2 = 16 slots per cell
    row, col = np.array([3, 0]), np.array([5, 0])
    behind, batch = np.array([True, False]), np.array([1, 0])
    # laid out (B, S, Hc, Wc) = (2, 16, 2, 2). Return 0: pixel (3 % 2) * 4 + 5 % 4 = 5 of its cell, behind,
    # so slot 5 * 2 + 1 = 11 of image 1 (16 + 11 = 27 of all); its cell (3 // 2, 5 // 4) = (1, 1)
    assert net.slots(row, col, behind, (2, 4, 8), batch).tolist() == [(27 * 2 + 1) * 2 + 1, 0]


def test_labels_are_the_argmax_of_the_logits() -> None:
    torch.manual_seed(0)
    net = RangeSegNet(SegmenterConfig(cols=64, channels=(8, 16))).eval()
    image = torch.randn(2, 5, 8, 64)
    rng = np.random.default_rng(0)
    row, col = rng.integers(0, 8, 300), rng.integers(0, 64, 300)
    slots = torch.from_numpy(
        net.slots(row, col, rng.uniform(size=300) < 0.3, (2, 8, 64), rng.integers(0, 2, 300))
    )
    with torch.inference_mode():
        logits = net(image, slots)
        assert logits.shape == (300, 4)
        assert torch.equal(net.labels(image, slots), logits.argmax(dim=1).to(torch.uint8))


def test_fusing_batch_norms_keeps_the_logits() -> None:
    torch.manual_seed(1)
    net = RangeSegNet(SegmenterConfig(cols=64, channels=(8, 16)))
    net.train()
    with torch.no_grad():  # running statistics away from the identity, so that fusing has work to do
        for _ in range(3):
            net.cells(torch.randn(2, 5, 8, 64) * 3 + 1)
    net.eval()
    image = torch.randn(1, 5, 8, 64)
    slots = torch.arange(0, 8 * 64 // 8 * 16, 7)
    with torch.inference_mode():
        before = net(image, slots)
        after = net.fuse_for_inference()(image, slots)
    assert torch.allclose(before, after, atol=1e-4)


def test_the_azimuth_wraps_around() -> None:
    # a circular network: rolling the image by whole cells rolls the cell features the same way
    torch.manual_seed(2)
    net = RangeSegNet(SegmenterConfig(cols=64, channels=(8, 16))).eval()
    image = torch.randn(1, 5, 8, 64)
    with torch.inference_mode():
        a = net.cells(torch.roll(image, 16, dims=3))
        b = torch.roll(net.cells(image), 4, dims=3)
    assert torch.allclose(a, b, atol=1e-5)


def test_each_return_reads_its_own_cell_and_slot() -> None:
    net = RangeSegNet(SegmenterConfig(cols=16, stem=(2, 4), channels=(4, 8))).eval()
    b, h, w = 2, 4, 16  # cells of 2 x 4 pixels: a 2 x 4 grid per image, S = 2 * 4 * 2 = 16 slots a cell
    hc, wc, s, k = 2, 4, 16, 4

    def cells(image: torch.Tensor) -> torch.Tensor:  # each cell's feature is its flat index
        return torch.arange(b * hc * wc, dtype=torch.float32).reshape(b, 1, hc, wc)

    net.cells = cells  # type: ignore[method-assign]
    net.classify = torch.nn.Conv2d(1, k * s, 1)  # channel j (class-major: j = class * S + slot) adds 1000 j
    with torch.no_grad():
        net.classify.weight.fill_(1.0)
        assert net.classify.bias is not None
        net.classify.bias.copy_(torch.arange(k * s, dtype=torch.float32) * 1000)
    # (batch, row, col, behind) -> cell (b * 2 + row // 2) * 4 + col // 4,
    #                              slot ((row % 2) * 4 + col % 4) * 2 + behind
    returns = [(0, 0, 0, False), (0, 3, 13, True), (1, 2, 6, False), (1, 1, 15, True)]
    expected = [(0, 0), (7, 11), (13, 4), (11, 15)]
    bi, row, col, behind = (np.array(v) for v in zip(*returns, strict=True))
    slots = torch.from_numpy(net.slots(row, col, behind.astype(bool), (b, h, w), bi))
    with torch.no_grad():
        out = net(torch.zeros(b, 5, h, w), slots)
    for (cell, slot), logits in zip(expected, out, strict=True):
        assert logits.tolist() == [cell + 1000.0 * (c * s + slot) for c in range(k)]


def test_roughness_by_hand() -> None:
    image = torch.zeros(1, 5, 2, 6)
    image[0, 0] = torch.tensor([[1.0, 1.0, 1.0, 1.0, 1.0, 1.0], [1.0, 1.1, 1.0, 1.0, 0.0, 1.0]])
    image[0, 4] = 1.0
    image[0, 4, 1, 4] = 0.0  # no return: neither it nor its neighbours have a roughness
    rough = roughness(image)
    assert rough.shape == (1, 1, 2, 6)
    assert torch.equal(rough[0, 0, 0], torch.zeros(6))  # a flat row
    # pixel 0 reads pixel 5 (the azimuth wraps) and pixel 1: |1 + 1.1 - 2| / 1 = 0.1, log1p(0.1 / scale)
    k = float(np.log1p(0.1 / ROUGH_SCALE))
    # pixel 1: |1 + 1 - 2.2| / 1.1
    k1 = float(np.log1p(0.2 / 1.1 / ROUGH_SCALE))
    torch.testing.assert_close(rough[0, 0, 1], torch.tensor([k, k1, k, 0.0, 0.0, 0.0]))


def test_checkpoints_without_roughness_read_as_without() -> None:
    old = SegmenterConfig().to_dict()
    del old["roughness"]
    assert SegmenterConfig.from_dict(old).roughness is False
    assert SegmenterConfig.from_dict(SegmenterConfig().to_dict()).roughness is True
    assert RangeSegNet(SegmenterConfig(roughness=False)).stem[0].in_channels == 5
    assert RangeSegNet(SegmenterConfig()).stem[0].in_channels == 6


def test_argmax_classes_is_the_first_highest_class_and_nans_compare_false() -> None:
    torch.manual_seed(0)
    logits = torch.randn(4, 1000)
    logits[:, :10] = 0.5  # ties: the first class wins, as torch.argmax gives it
    assert torch.equal(argmax_classes(logits), logits.argmax(0).to(torch.uint8))
    nan = float("nan")
    # by hand, a column each: class 1 kept over a later NaN; a NaN first, which nothing beats; a tie with a
    # NaN between; a NaN between 0 and the larger 2, which still wins
    odd = torch.tensor([[0.0, nan, 2.0, 0.0], [1.0, 0.0, nan, nan], [nan, 3.0, 2.0, 2.0]])
    assert argmax_classes(odd).tolist() == [1, 0, 0, 2]
