"""IrisEncoder: a small CNN from a Pole-Image (B, 1, 80, 360) to a 128-D L2-normalised descriptor.

Reads top to bottom. The bearing axis is periodic, so every convolution pads it circularly and every
pooling step along it keeps the period, and the head pools over the bearing; before all that, the image is
rolled to a canonical bearing computed from its own content (``canonical_roll``). The descriptor is therefore
unchanged, exactly, when the image is rolled by any number of columns: a scan's heading does not matter.
Checkpoints carry the config and a format version, so that inference rebuilds the model without the
training code.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import numpy.typing as npt
import torch
from torch import nn
from torch.nn import functional as F  # noqa: N812


@dataclass(frozen=True)
class EncoderConfig:
    rows: int = 80  # height bands of the input image
    cols: int = 360  # bearing columns of the input image
    # the input's occupancy averaged over (height, bearing) cells first: (80, 360) -> (20, 90), 20 cm x 4 deg
    stem_pool: tuple[int, int] = (4, 4)
    channels: tuple[int, ...] = (12, 24, 48)  # per stage
    # pooling after each stage, (height, bearing); the bearing pools must divide its length
    pools: tuple[tuple[int, int], ...] = ((2, 2), (2, 1), (1, 1))
    dim: int = 128  # descriptor size
    hidden: int = 256  # width of the head

    def to_dict(self) -> dict[str, object]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, object]) -> EncoderConfig:
        fields = dict(d)
        fields["channels"] = tuple(fields["channels"])  # type: ignore[arg-type]
        fields["pools"] = tuple(tuple(p) for p in fields["pools"])  # type: ignore[attr-defined]
        fields["stem_pool"] = tuple(fields["stem_pool"])  # type: ignore[arg-type]
        return cls(**fields)  # type: ignore[arg-type]


def _mean_pool(x: torch.Tensor, k: tuple[int, int]) -> torch.Tensor:
    """Average over non-overlapping (kh, kw) cells, as a depthwise strided convolution with constant
    weights (several times faster than avg_pool2d on the CPU)."""
    c = x.shape[1]
    w = torch.full((c, 1, *k), 1.0 / (k[0] * k[1]), dtype=x.dtype, device=x.device)
    return F.conv2d(x, w, stride=k, groups=c)


def canonical_roll(x: torch.Tensor) -> torch.Tensor:
    """Each image rolled along the bearing so that the first harmonic of its column profile has phase 0.

    Rolling an image by s columns turns that phase by exactly 2 pi s / W, so every roll of an image gives
    the same canonical image: what follows is invariant to the heading, exactly. (B, C, H, W) -> same.
    """
    b, w = x.shape[0], x.shape[3]
    profile = x.sum(dim=(1, 2)).double()  # (B, W)
    t = torch.arange(w, dtype=torch.float64, device=x.device) * (2 * torch.pi / w)
    phase = torch.atan2(-(profile * torch.sin(t)).sum(dim=1), (profile * torch.cos(t)).sum(dim=1))
    shift = torch.round(phase * (w / (2 * torch.pi))).long() % w  # (B,)
    idx = (torch.arange(w, device=x.device)[None, :] - shift[:, None]) % w  # out[t] = x[t - shift]
    return torch.gather(x, 3, idx[:, None, None, :].expand(b, x.shape[1], x.shape[2], w))


class CircularConv(nn.Module):
    """3x3 convolution, circular along the bearing (the last axis), zero-padded along the height."""

    def __init__(self, c_in: int, c_out: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(c_in, c_out, kernel_size=3, padding=0, bias=False)
        self.norm: nn.Module = nn.BatchNorm2d(c_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = F.pad(x, (1, 1, 0, 0), mode="circular")
        x = F.pad(x, (0, 0, 1, 1))
        return F.relu(self.norm(self.conv(x)))


class IrisEncoder(nn.Module):
    def __init__(self, config: EncoderConfig) -> None:
        super().__init__()
        self.config = config
        stages: list[nn.Module] = []
        c_prev = 1
        for c in config.channels:
            stages.append(CircularConv(c_prev, c))
            c_prev = c
        self.stages = nn.ModuleList(stages)
        assert len(config.pools) == len(config.channels)
        assert config.cols % config.stem_pool[1] == 0, "pooling along the bearing must keep its period"
        rows, cols = config.rows // config.stem_pool[0], config.cols // config.stem_pool[1]
        for ph, pw in config.pools:
            assert cols % pw == 0, "pooling along the bearing must keep its period"
            rows, cols = rows // ph, cols // pw
        assert rows >= 1, "image too small for the stages"
        self.out_rows = rows
        self.stride = config.cols // cols  # along the bearing, columns
        self.head = nn.Sequential(
            nn.Linear(2 * c_prev * self.out_rows, config.hidden),
            nn.ReLU(),
            nn.Linear(config.hidden, config.dim),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b = x.shape[0]
        assert x.shape[1:] == (1, self.config.rows, self.config.cols), x.shape  # (B, 1, 80, 360)
        x = canonical_roll(x)  # the heading no longer matters
        x = _mean_pool(x, self.config.stem_pool)  # (B, 1, 20, 90): occupancy density
        for stage, pool in zip(self.stages, self.config.pools, strict=True):
            x = stage(x)
            if pool != (1, 1):
                x = _mean_pool(x, pool)  # (B, 16, 10, 45), (B, 32, 5, 45), (B, 64, 5, 45)
        # over the bearing: the mean and the strongest response of each channel and height band
        x = torch.cat([x.mean(dim=3), x.amax(dim=3)], dim=1)  # (B, 2C, H')
        x = self.head(x.reshape(b, -1))  # (B, dim)
        return F.normalize(x, dim=1)

    def fuse_for_inference(self) -> IrisEncoder:
        """Fold each batch norm into its convolution (eval only: the same outputs, fewer operations)."""
        assert not self.training, "fuse in eval mode"
        for stage in self.stages:
            assert isinstance(stage, CircularConv)
            if isinstance(stage.norm, nn.BatchNorm2d):
                stage.conv = torch.nn.utils.fusion.fuse_conv_bn_eval(stage.conv, stage.norm)
                stage.norm = nn.Identity()
        return self

    def embed(self, images: npt.NDArray[np.generic], batch: int = 256) -> npt.NDArray[np.float32]:
        """Descriptors of (M, rows, cols) images (0/1, any numeric dtype), in batches, without gradients:
        (M, dim) float32. The caller sets the mode (eval for inference)."""
        out = np.zeros((len(images), self.config.dim), np.float32)
        with torch.inference_mode():
            for k in range(0, len(images), batch):
                x = torch.from_numpy(np.ascontiguousarray(images[k : k + batch], dtype=np.float32))[:, None]
                out[k : k + batch] = self(x).numpy()
        return out

    def n_params(self) -> int:
        return sum(p.numel() for p in self.parameters())
