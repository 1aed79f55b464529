"""RangeSegNet: a small range-image CNN (the SalsaNext / RangeNet++ family) with a per-return head.

Reads top to bottom. The range image (B, 5, 64, 2048) is cut by a strided stem into (2 x 4)-pixel cells
(most of the cost of a CNN on a CPU is in the full-resolution layers, so there are none); a U-Net of 3x3
convolutions over those cells, circular along the azimuth (the image wraps around), gives every cell a
feature vector with the context of a few metres; a 1x1 convolution then classifies, for each cell, every
one of its pixels twice: the pixel's nearest return and the returns behind it (where a wall is seen past
a car's edge). Every return reads the logits of its pixel and its place in it: static, vehicle, person
or foliage. Checkpoints carry the config and a format version, so
inference rebuilds the model without the training code.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import numpy.typing as npt
import torch
from torch import nn
from torch.nn import functional as F  # noqa: N812

from poleimage.segmentation.classes import N_CLASSES
from poleimage.segmentation.range_image import IMAGE_CHANNELS


@dataclass(frozen=True)
class SegmenterConfig:
    # azimuth columns of the range image (its rows are the sensor's lasers): about one HDL-64E firing each;
    # at 1024 two firings share a pixel, and people were found half as often (README, "Segmentation")
    cols: int = 2048
    stem: tuple[int, int] = (2, 4)  # (rows, cols) of range-image pixels per cell
    channels: tuple[int, ...] = (16, 32, 64)  # per U-Net level; each level halves the cell grid
    n_classes: int = N_CLASSES

    def to_dict(self) -> dict[str, object]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, object]) -> SegmenterConfig:
        fields = dict(d)
        fields["stem"] = tuple(fields["stem"])  # type: ignore[arg-type]
        fields["channels"] = tuple(fields["channels"])  # type: ignore[arg-type]
        return cls(**fields)  # type: ignore[arg-type]

    @property
    def row_multiple(self) -> int:
        """The range image's rows are padded to a multiple of this."""
        return int(self.stem[0] * 2 ** (len(self.channels) - 1))


class Conv(nn.Module):
    """3x3 convolution (stride 1 or 2), circular along the azimuth, zero-padded along the elevation; ReLU."""

    def __init__(self, c_in: int, c_out: int, stride: int = 1) -> None:
        super().__init__()
        self.conv = nn.Conv2d(c_in, c_out, 3, stride=stride, padding=(1, 0), bias=False)
        self.norm: nn.Module = nn.BatchNorm2d(c_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(self.norm(self.conv(F.pad(x, (1, 1, 0, 0), mode="circular"))))


class RangeSegNet(nn.Module):
    def __init__(self, config: SegmenterConfig) -> None:
        super().__init__()
        self.config = config
        c = config.channels
        self.stem = nn.Sequential(
            nn.Conv2d(IMAGE_CHANNELS, c[0], config.stem, stride=config.stem), nn.ReLU(), Conv(c[0], c[0])
        )
        self.down = nn.ModuleList(
            nn.Sequential(Conv(c[k], c[k + 1], stride=2), Conv(c[k + 1], c[k + 1])) for k in range(len(c) - 1)
        )
        # the way up adds each level, brought to the width of the one above, to that level (LinkNet): no
        # concatenation, so the top level's convolution stays as narrow as the stem
        self.lift = nn.ModuleList(
            nn.Conv2d(c[k + 1], c[k], 1, bias=False) for k in reversed(range(len(c) - 1))
        )
        self.up = nn.ModuleList(Conv(c[k], c[k]) for k in reversed(range(len(c) - 1)))
        # the head classifies, for every cell, each of its pixels twice: the pixel's nearest return, and the
        # returns behind it (a wall seen past a car's edge); its channels are class-major, (K, S)
        self.classify = nn.Conv2d(c[0], config.stem[0] * config.stem[1] * 2 * config.n_classes, 1)

    def cells(self, image: torch.Tensor) -> torch.Tensor:
        """(B, 5, H, W) range images -> (B, C0, H / sh, W / sw) cell features."""
        assert image.shape[1] == IMAGE_CHANNELS, image.shape
        assert image.shape[2] % self.config.row_multiple == 0, image.shape
        # the azimuth too, or a return would read the cell of the next row
        assert image.shape[3] % (self.config.stem[1] * 2 ** (len(self.config.channels) - 1)) == 0, image.shape
        x = self.stem(image)  # (B, 16, 32, 512)
        skips = [x]
        for level in self.down:
            x = level(x)  # (B, 32, 16, 256), (B, 64, 8, 128)
            skips.append(x)
        for lift, level, skip in zip(self.lift, self.up, reversed(skips[:-1]), strict=True):
            x = level(F.interpolate(lift(x), size=skip.shape[2:]) + skip)
        out: torch.Tensor = x
        return out  # (B, 16, 32, 512)

    def slots(
        self,
        row: npt.NDArray[np.integer],
        col: npt.NDArray[np.integer],
        behind: npt.NDArray[np.bool_],
        shape: tuple[int, int, int],
        batch: npt.NDArray[np.integer] | None = None,
    ) -> npt.NDArray[np.int64]:
        """Where each return reads its logits: (P,) int64 flat index into the head's output of a batch of
        ``shape`` (B, H, W) range images. row, col: (P,) the return's pixel; behind: (P,) the return lies
        behind its pixel's nearest; batch: (P,) its image in the batch (None: all in image 0)."""
        sh, sw = self.config.stem
        _, h, w = shape
        hc, wc = h // sh, w // sw
        r, c = row.astype(np.int64), col.astype(np.int64)
        cell = (r // sh) * wc + c // sw
        if batch is not None:
            cell += batch.astype(np.int64) * (hc * wc)
        out: npt.NDArray[np.int64] = (cell * (sh * sw) + (r % sh) * sw + c % sw) * 2 + behind
        return out

    def forward(self, image: torch.Tensor, slots: torch.Tensor) -> torch.Tensor:
        """Logits of every return: (P, n_classes). image: (B, 5, H, W); slots: (P,) from ``slots``."""
        logits = self._slot_logits(image)  # (B, K, S, Hc, Wc), S = sh * sw * 2 slots per cell
        k = logits.shape[1]
        out: torch.Tensor = logits.permute(0, 3, 4, 2, 1).reshape(-1, k)[slots]  # (P, K)
        return out

    def labels(self, image: torch.Tensor, slots: torch.Tensor) -> torch.Tensor:
        """The class of every return: (P,) uint8, the argmax of ``forward``'s logits."""
        logits = self._slot_logits(image)  # (B, K, S, Hc, Wc)
        # argmax over K by comparisons: torch's argmax over a strided axis is ten times slower on the CPU
        top, best = logits[:, 0], torch.zeros(logits[:, 0].shape, dtype=torch.uint8)
        for k in range(1, logits.shape[1]):
            better = logits[:, k] > top
            top = torch.where(better, logits[:, k], top)
            best[better] = k
        out: torch.Tensor = best.permute(0, 2, 3, 1).reshape(-1)[slots]  # (P,)
        return out

    def _slot_logits(self, image: torch.Tensor) -> torch.Tensor:
        logits = self.classify(self.cells(image))  # (B, K * S, Hc, Wc), class-major
        b, _, hc, wc = logits.shape
        out: torch.Tensor = logits.reshape(b, self.config.n_classes, -1, hc, wc)
        return out

    def fuse_for_inference(self) -> RangeSegNet:
        """Fold each batch norm into its convolution (eval only: the same outputs, fewer operations)."""
        assert not self.training, "fuse in eval mode"
        for m in self.modules():
            if isinstance(m, Conv) and isinstance(m.norm, nn.BatchNorm2d):
                m.conv = torch.nn.utils.fusion.fuse_conv_bn_eval(m.conv, m.norm)
                m.norm = nn.Identity()
        return self

    def n_params(self) -> int:
        return sum(p.numel() for p in self.parameters())
