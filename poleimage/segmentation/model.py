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
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from torch import nn
from torch.nn import functional as F  # noqa: N812

from poleimage.segmentation.classes import N_CLASSES
from poleimage.segmentation.range_image import IMAGE_CHANNELS

ROUGHNESS_CHANNELS = 1
# a range that leaves the line through its neighbours by this share of itself reads 1: about the real
# foliage's median (0.6 %; walls 0.2 %, cars 0.3 %, on the real kitti07 scans)
ROUGH_SCALE = 0.006


@dataclass(frozen=True)
class SegmenterConfig:
    # azimuth columns of the range image (its rows are the sensor's lasers, ``range_grid``): about one
    # HDL-64E firing each; at 1024 two firings share a pixel, and people were found half as often (README,
    # "Segmentation"); a sensor of 1024 firings a turn has each shown two columns wide
    cols: int = 2048
    stem: tuple[int, int] = (2, 4)  # (rows, cols) of range-image pixels per cell
    # per U-Net level; each level halves the cell grid. A fourth level (cells of 16 x 32 pixels) sees a
    # car, a truck or a wall whole at 5-10 m: real vehicles 0.53 from 0.45, a fifth level 0.48 (README)
    channels: tuple[int, ...] = (16, 32, 64, 128)
    n_classes: int = N_CLASSES
    # one more input channel: how far each pixel's range leaves the line through its neighbours along the
    # azimuth (``roughness``); checkpoints without the field read as False
    roughness: bool = True

    def to_dict(self) -> dict[str, object]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, object]) -> SegmenterConfig:
        fields = dict(d)
        fields["stem"] = tuple(fields["stem"])  # type: ignore[arg-type]
        fields["channels"] = tuple(fields["channels"])  # type: ignore[arg-type]
        fields.setdefault("roughness", False)
        return cls(**fields)  # type: ignore[arg-type]

    @property
    def in_channels(self) -> int:
        """Input channels of the network's stem: the range image's and, with ``roughness``, one more."""
        return IMAGE_CHANNELS + (ROUGHNESS_CHANNELS if self.roughness else 0)

    @property
    def row_multiple(self) -> int:
        """The range image's rows are padded to a multiple of this."""
        return int(self.stem[0] * 2 ** (len(self.channels) - 1))


def roughness(image: torch.Tensor) -> torch.Tensor:
    """(B, 5, H, W) range images -> (B, 1, H, W): per pixel, ``log1p(|r_prev + r_next - 2 r| / r /
    ROUGH_SCALE)`` of its range r and its neighbours' along the azimuth (circular), 0 where the pixel or
    a neighbour holds no return.

    Leaves and needles scatter a beam's neighbours in depth; a wall, a car or the road stays close to the
    line through them. At 15 m the foliage's 9 cm is 0.005 of the scaled range channel, too small for a
    linear stem to weigh against the range itself: hence a channel of its own, relative to the range.
    Across the lasers the same measure does not tell foliage on the real scans (KITTI's returns land a
    row off now and then: medians 0.85 foliage, 0.80 static), so there is none.
    """
    r, hit = image[:, :1], image[:, 4:] > 0  # (B, 1, H, W)
    # each pixel's neighbours along the azimuth, which wraps around
    rw = torch.cat([r[..., -1:], r, r[..., :1]], 3)  # (B, 1, H, W + 2)
    hw = torch.cat([hit[..., -1:], hit, hit[..., :1]], 3)
    ok = hit & hw[..., :-2] & hw[..., 2:]
    d = (rw[..., :-2] + rw[..., 2:] - 2 * r).abs_().div_(r.abs().clamp_min(1e-4))
    return d.div_(ROUGH_SCALE).log1p_().masked_fill_(~ok, 0.0)


def argmax_classes(logits: torch.Tensor) -> torch.Tensor:
    """(K, P) logits -> (P,) uint8, the first class of the highest logit of each column, by comparisons
    (torch's argmax over the short axis is ten times slower on the CPU). A NaN compares false: it never
    takes a column over from a number, and a column whose first logit is NaN stays class 0."""
    top, best = logits[0].clone(), torch.zeros(logits.shape[1], dtype=torch.uint8)
    for k in range(1, logits.shape[0]):
        better = logits[k] > top
        torch.where(better, logits[k], top, out=top)
        best.masked_fill_(better, k)
    return best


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
            nn.Conv2d(config.in_channels, c[0], config.stem, stride=config.stem), nn.ReLU(), Conv(c[0], c[0])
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
        if self.config.roughness:
            image = torch.cat([image, roughness(image)], 1)  # (B, 6, H, W)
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
        ``shape`` (B, H, W) range images, laid out (B, S, Hc, Wc): S slots per cell, on the cell grid.
        row, col: (P,) the return's pixel; behind: (P,) the return lies behind its pixel's nearest; batch:
        (P,) its image in the batch (None: all in image 0)."""
        sh, sw = self.config.stem
        _, h, w = shape
        hc, wc = h // sh, w // sw
        # one image's slots number under 2^31: int32 arithmetic there (a third faster), int64 for a batch
        kind: type[np.signedinteger[Any]] = np.int32 if batch is None else np.int64
        r, c = row.astype(kind, copy=False), col.astype(kind, copy=False)
        slot = ((r % sh) * sw + c % sw) * 2 + behind.astype(kind)
        if batch is not None:
            slot += batch.astype(np.int64) * (sh * sw * 2)
        out: npt.NDArray[np.int64] = ((slot * hc + r // sh) * wc + c // sw).astype(np.int64, copy=False)
        return out

    def forward(self, image: torch.Tensor, slots: torch.Tensor) -> torch.Tensor:
        """Logits of every return: (P, n_classes). image: (B, 5, H, W); slots: (P,) from ``slots``."""
        return self._gather(image, slots).T  # (P, K)

    def labels(self, image: torch.Tensor, slots: torch.Tensor) -> torch.Tensor:
        """The class of every return: (P,) uint8, the argmax of ``forward``'s logits."""
        return argmax_classes(self._gather(image, slots))

    def logits(self, image: torch.Tensor, slots: torch.Tensor) -> torch.Tensor:
        """``forward``'s logits laid out (n_classes, P), as ``argmax_classes`` takes them."""
        return self._gather(image, slots)

    def _gather(self, image: torch.Tensor, slots: torch.Tensor) -> torch.Tensor:
        """(K, P): the logits of the returns, read only where they are (a scan's returns fill about a
        quarter of the head's slots)."""
        logits = self._slot_logits(image)  # (B, K, S, Hc, Wc)
        k = logits.shape[1]
        per_class = logits.transpose(0, 1).reshape(k, -1)  # (K, B * S * Hc * Wc): a view when B is 1
        return per_class.index_select(1, slots)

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
