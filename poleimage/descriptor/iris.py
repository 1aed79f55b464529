"""The handcrafted baseline: a LiDAR-Iris descriptor of the Pole-Image, with no learning.

After LiDAR-Iris (Wang et al., IROS 2020), applied to the Pole-Image instead of a bird's-eye view:

1. Each row of the image is filtered along the bearing by a bank of 1-D log-Gabor filters (frequency domain,
   ``G(f) = exp(-log(f / f0)^2 / (2 log(sigma_on_f)^2))`` with ``f0 = 1 / wavelength``; ``scales``
   wavelengths from ``min_wavelength`` growing by ``mult``; LiDAR-Iris's values 4, 18, 1.6 and 0.75).
2. The code: two bits per cell and scale, the signs of the real and imaginary parts of the response, and a
   mask of the cells where the response is too weak to have a sign (empty rows, mostly).
3. The distance: the fraction of unmasked bits that differ, at the circular shift between the two codes
   that makes it smallest (LiDAR-Iris searches the shift around a phase-correlation estimate; here every
   shift is tried, exactly, by FFT).

Codes are bool arrays (2 * scales, rows, cols); a heading change rolls the image, which the shift search
undoes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import torch
from pydantic import BaseModel, ConfigDict, Field
from scipy import fft as sp_fft

from poleimage.errors import PoleImageError

Bool = npt.NDArray[np.bool_]


class IrisConfig(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    scales: int = Field(4, ge=1, description="log-Gabor filters in the bank")
    min_wavelength: float = Field(18.0, gt=2.0, description="shortest wavelength, columns")
    mult: float = Field(1.6, gt=1.0, description="ratio between successive wavelengths")
    sigma_on_f: float = Field(0.75, gt=0.0, lt=1.0, description="bandwidth of each filter")
    mask_eps: float = Field(1e-4, ge=0.0, description="responses weaker than this carry no bit")


@dataclass(frozen=True)
class IrisCode:
    """Codes of M images: bits and validity, (M, 2 * scales, rows, cols) bool."""

    bits: Bool
    valid: Bool

    def __len__(self) -> int:
        return len(self.bits)

    def __getitem__(self, k: slice | npt.NDArray[np.int64]) -> IrisCode:
        return IrisCode(self.bits[k], self.valid[k])


def log_gabor_bank(cols: int, config: IrisConfig | None = None) -> npt.NDArray[np.float64]:
    """(scales, cols) frequency responses of the filters, for an FFT of length ``cols``."""
    cfg = config or IrisConfig()
    f = np.fft.fftfreq(cols)
    bank = np.zeros((cfg.scales, cols))
    pos = f > 0  # one-sided: the response is analytic, so its real and imaginary parts both carry phase
    for s in range(cfg.scales):
        f0 = 1.0 / (cfg.min_wavelength * cfg.mult**s)
        bank[s, pos] = np.exp(-(np.log(f[pos] / f0) ** 2) / (2 * np.log(cfg.sigma_on_f) ** 2))
    return bank


def iris_codes(images: npt.ArrayLike, config: IrisConfig | None = None) -> IrisCode:
    """LiDAR-Iris codes of (M, rows, cols) Pole-Images (or one (rows, cols) image)."""
    cfg = config or IrisConfig()
    img = np.asarray(images, dtype=np.float32)
    if img.ndim == 2:
        img = img[None]
    if img.ndim != 3:
        raise PoleImageError(f"images must be (M, rows, cols), got {img.shape}")
    cols = img.shape[2]
    bank = log_gabor_bank(cols, cfg)
    spec = sp_fft.fft(img, axis=2, workers=-1)  # (M, rows, cols) complex64
    # (M, scales, rows, cols)
    resp = sp_fft.ifft(spec[:, None] * bank.astype(np.float32)[None, :, None, :], axis=3, workers=-1)
    bits = np.concatenate([resp.real > 0, resp.imag > 0], axis=1)
    strong = np.abs(resp) > cfg.mask_eps
    valid = np.concatenate([strong, strong], axis=1)
    return IrisCode(bits=bits, valid=valid)


def _spectra(code: IrisCode) -> torch.Tensor:
    """(F, M * 2, K) spectra along the bearing of the planes (bits & valid, valid) of each code,
    K = channels x rows; frequency first, for batched products."""
    m, c, r, t = code.bits.shape
    planes = np.stack([code.bits & code.valid, code.valid], axis=1).reshape(m * 2, c * r, t)
    spec = torch.fft.rfft(torch.from_numpy(planes.astype(np.float32)), dim=2)  # (M * 2, K, F)
    out: torch.Tensor = spec.permute(2, 0, 1).contiguous()
    return out


def iris_distances(query: IrisCode, db: IrisCode, chunk: int = 128) -> npt.NDArray[np.float64]:
    """(Q, D) LiDAR-Iris distances in [0, 1]: the fraction of differing valid bits, at the best shift.

    LiDAR-Iris estimates the shift by phase correlation and then tries the columns around it (and half a
    turn on); here every shift is tried at once, exactly, by circular cross-correlation of the bit planes
    in the frequency domain, so the result is the minimum over all shifts. A pair with no valid bit in
    common is at distance 1.
    """
    if db.bits.shape[1:] != query.bits.shape[1:]:
        raise PoleImageError("query and database codes differ in shape")
    cols = query.bits.shape[3]
    # planes: A1 = bits & valid, A0 = valid; at shift s, with B likewise:
    #   valid in both  n(s) = corr(A0, B0)
    #   differing      d(s) = corr(A1, B0) + corr(A0, B1) - 2 corr(A1, B1)
    out = np.ones((len(query), len(db)))
    with torch.inference_mode():
        fq_all = _spectra(query)  # (F, Q * 2, K)
        for d0 in range(0, len(db), chunk):
            fd = _spectra(db[d0 : d0 + chunk]).conj().transpose(1, 2)  # (F, K, D * 2)
            nd = fd.shape[2] // 2
            for q0 in range(0, len(query), chunk):
                fq = fq_all[:, 2 * q0 : 2 * (q0 + chunk)]
                nq = fq.shape[1] // 2
                prod = torch.bmm(fq, fd)  # (F, Q * 2, D * 2)
                corr = torch.fft.irfft(prod, n=cols, dim=0).reshape(cols, nq, 2, nd, 2)  # (T, Q, a, D, b)
                # a: 0 = A1, 1 = A0; b: 0 = B1, 1 = B0
                n = corr[:, :, 1, :, 1]
                diff = corr[:, :, 0, :, 1] + corr[:, :, 1, :, 0] - 2 * corr[:, :, 0, :, 0]
                hd = torch.where(n > 0.5, diff.clamp(min=0) / n.clamp(min=0.5), torch.ones_like(n))
                out[q0 : q0 + nq, d0 : d0 + nd] = hd.amin(dim=0).double().numpy()
    return out
