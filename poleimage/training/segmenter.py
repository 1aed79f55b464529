"""Training the range-image segmenter on labelled scans (the simulator's SemanticKITTI labels).

Every scan is randomised each time it is drawn so that what the network learns carries over to real
sensors: a random heading and mirror image (the street may run any way), a small scale and height change
(another mounting), each laser a little off its nominal elevation and the sensor a little tilted (real
lasers and cars), range noise along the ray and a random share of returns dropped (another sensor's noise
and dropout). Scans of several beam layouts train one network: each is projected onto its own sensor's
range image. People are pasted in from other scans as each scan is drawn (rotate-pasting about the
sensor's axis: a turn keeps every return's range and elevation, so the person is sampled as the sensor
would see it at its new bearing), because a scan holds a few and the network must see many to tell a
standing person from a pole. The loss is cross-entropy over every return, each class weighted by the
fourth root of its inverse frequency. The best epoch by the mean IoU of vehicle, person and foliage on the
validation scans is kept as ``best.pt``; ``last.pt`` is written after each epoch.
"""

from __future__ import annotations

import copy
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from pydantic import BaseModel, ConfigDict, Field
from torch.nn import functional as F  # noqa: N812

from poleimage.errors import PoleImageError
from poleimage.io.kitti import read_kitti_bin
from poleimage.segmentation.classes import FOLIAGE, IGNORE, N_CLASSES, PERSON, STATIC, from_semantic_kitti
from poleimage.segmentation.model import RangeSegNet, SegmenterConfig
from poleimage.segmentation.range_image import (
    BEHIND_M,
    MIN_RANGE_M,
    ProjectionConfig,
    nearest_per_pixel,
    pixel_of,
    project,
)
from poleimage.segmentation.segmenter import range_grid, segmenter_checkpoint
from poleimage.sensors import profile, tell_sensor
from poleimage.sim.dataset import load_dataset
from poleimage.training.losses import lovasz_softmax
from poleimage.training.reproducible import reproducible

log = logging.getLogger(__name__)


class SegmenterTrainConfig(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    epochs: int = Field(12, ge=1)
    batch: int = Field(4, ge=1, description="scans per step")
    lr: float = Field(
        2e-3, gt=0.0, description="Adam's peak learning rate (one cycle: up over 10 %, then down)"
    )
    yaw: bool = Field(True, description="turn each scan by a random heading")
    mirror: bool = Field(True, description="mirror half of the scans left to right")
    scale: float = Field(0.05, ge=0.0, lt=0.5, description="random scale within 1 +- this")
    z_shift_m: float = Field(0.15, ge=0.0, description="random height shift within +- this")
    range_noise_m: float = Field(
        0.01, ge=0.0, description="noise added along each ray, its 1-sigma drawn per scan within [0, this]"
    )
    drop: float = Field(0.3, ge=0.0, lt=1.0, description="up to this share of returns dropped")
    # both off by default: at the default budget they cost the simulated validation and the real kitti07
    # scans IoU (README, "Segmentation")
    laser_jitter_deg: float = Field(
        0.0, ge=0.0, description="1-sigma offset of each laser from its nominal elevation, per scan"
    )
    tilt_deg: float = Field(0.0, ge=0.0, description="1-sigma roll and pitch of the sensor, per scan")
    weight_power: float = Field(
        0.25,
        ge=0.0,
        le=1.0,
        description="each class weighs its share to the minus this (0.25: the fourth root); at 0.5 the "
        "rare person class claimed thin static things: 39 % of pole, 25 % of furniture returns",
    )
    lovasz: float = Field(
        0.0,
        ge=0.0,
        description="weight of the Lovasz-softmax loss beside the cross-entropy (SalsaNext's pair); off: "
        "at 1.0 the simulated validation town's people were found 0.49 of the time (0.006 without) but its "
        "poles, trunks and furniture fell from 0.89, 0.88, 0.88 right to 0.69, 0.58, 0.66, and the "
        "evaluation city's first revisit kept 4 of 10 true change proposals for 77 of 152 in all",
    )
    paste_people: int = Field(
        8,
        ge=0,
        description="people pasted into each scan as it is drawn, each one of the training scans' people "
        "turned about the sensor's axis (PolarMix's rotate-pasting)",
    )
    paste_two_wheelers: int = Field(
        0, ge=0, description="parked bicycles and motorcycles of the training scans pasted into each scan"
    )
    paste_furniture: int = Field(
        0, ge=0, description="pieces of street furniture of the training scans pasted into each scan"
    )
    thin_weight: float = Field(
        1.0,
        gt=0.0,
        description="returns of trunks, poles, signs, furniture and parked two-wheelers weigh this many "
        "times their class's weight: change detection reads them, and they are a sliver of the returns",
    )
    seed: int = 0
    threads: int = Field(2, ge=1)


class SegmenterTrainingError(PoleImageError):
    """Training cannot start: no labelled scans, or a data set without labels."""


@dataclass(frozen=True)
class LabelledScan:
    """One scan with its labels. xyz: (N, 3) float32 sensor frame; semantic: (N,) uint16 SemanticKITTI
    classes; classes: (N,) uint8 the segmenter's (IGNORE: none); instance: (N,) uint16 the object each
    return lies on (0: none)."""

    xyz: npt.NDArray[np.float32]
    semantic: npt.NDArray[np.uint16]
    classes: npt.NDArray[np.uint8]
    sensor: str
    source: str
    instance: npt.NDArray[np.uint16] | None = None


def labelled_scans(paths: Sequence[str | Path], every: int = 1) -> list[LabelledScan]:
    """Every ``every``-th scan of each session of each data set with labels: simulated ones (their sensor
    from their config) or real KITTI-layout folders with ``labels/`` (the sensor told from the scans)."""
    out: list[LabelledScan] = []
    for path in paths:
        ds = load_dataset(path)
        for s in ds.sessions:
            if not (s.root / "labels").is_dir():
                raise SegmenterTrainingError(f"{s.root}: no labels/ folder: cannot train or score on it")
            for i in range(0, len(s), every):
                xyz = np.ascontiguousarray(read_kitti_bin(s.scan_path(i))[:, :3])
                sensor = s.sensor or tell_sensor(xyz)
                if sensor is None:
                    raise SegmenterTrainingError(f"{s.scan_path(i)}: its beam layout fits no known sensor")
                semantic, instance = s.labels(i)
                out.append(
                    LabelledScan(
                        xyz, semantic, from_semantic_kitti(semantic), sensor, str(s.scan_path(i)), instance
                    )
                )
    return out


def augment(
    xyz: npt.NDArray[np.float32], sensor: str, cfg: SegmenterTrainConfig, rng: np.random.Generator
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.int64]]:
    """A randomised copy of one scan of ``sensor`` and the indices of the returns it kept.

    Real lasers sit off their nominal elevations by a tenth of a degree or so, and a car pitches and
    rolls: both move returns between the range image's rows, and the simulator's exact beams never would.
    """
    keep = np.flatnonzero(rng.uniform(size=len(xyz)) >= rng.uniform(0.0, cfg.drop)) if cfg.drop else None
    p = (xyz if keep is None else xyz[keep]).astype(np.float64)
    r = np.maximum(np.linalg.norm(p, axis=1), 1e-3)
    if cfg.laser_jitter_deg > 0:
        grid = ProjectionConfig(elevations_deg=profile(sensor).elevations_deg)
        elev = np.arcsin(np.clip(p[:, 2] / r, -1.0, 1.0))
        laser = np.searchsorted(grid.band_edges(), elev)
        elev += np.deg2rad(rng.normal(0.0, cfg.laser_jitter_deg, size=len(grid.elevations_deg)))[laser]
        horiz = np.maximum(np.hypot(p[:, 0], p[:, 1]), 1e-6)
        p[:, :2] *= (r * np.cos(elev) / horiz)[:, None]
        p[:, 2] = r * np.sin(elev)
    if cfg.range_noise_m > 0:
        sigma = rng.uniform(0.0, cfg.range_noise_m)
        p *= (1.0 + rng.normal(0.0, sigma, size=len(p)) / r)[:, None]
    if cfg.tilt_deg > 0:
        roll, pitch = np.deg2rad(
            np.clip(rng.normal(0.0, cfg.tilt_deg, 2), -3 * cfg.tilt_deg, 3 * cfg.tilt_deg)
        )
        cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
        rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
        ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
        p = p @ (ry @ rx).T
    if cfg.yaw:
        a = rng.uniform(0, 2 * np.pi)
        c, s = np.cos(a), np.sin(a)
        p[:, :2] = p[:, :2] @ np.array([[c, s], [-s, c]])
    if cfg.mirror and rng.uniform() < 0.5:
        p[:, 1] = -p[:, 1]
    p *= rng.uniform(1 - cfg.scale, 1 + cfg.scale)
    p[:, 2] += rng.uniform(-cfg.z_shift_m, cfg.z_shift_m)
    idx = np.arange(len(xyz)) if keep is None else keep
    return p.astype(np.float32), idx


@dataclass(frozen=True)
class Instance:
    """One object cut out of a labelled scan: its returns (M, 3) float32 in that scan's sensor frame and
    their SemanticKITTI classes (M,) uint16 (a cyclist's bicycle stays a bicycle)."""

    xyz: npt.NDArray[np.float32]
    semantic: npt.NDArray[np.uint16]


# What can be pasted into a training scan (SemanticKITTI classes): people and riders; two-wheelers parked
# without a rider (a bicycle at a rack beside a pole, which the segmenter of 2026-12-16 called static 0.77 of
# the time); and street furniture, objects of static (and a planter's foliage) returns 2.5 m across at most.
PASTE_KINDS = ("person", "two-wheeler", "furniture")
_TWO_WHEELERS = (11, 15)  # bicycle, motorcycle
_FURNITURE = (52, 99)  # other-structure (a cabinet), other-object (a bench, a bin, a rack, ...)
_FURNITURE_ACROSS_M = 2.5
# the thin static things change detection reads (trunk, pole, traffic-sign, other-object) and the parked
# two-wheelers beside them: what ``SegmenterTrainConfig.thin_weight`` weighs up
THIN = (71, 80, 81, 99, *_TWO_WHEELERS)


def _kind_of(
    semantic: npt.NDArray[np.uint16], classes: npt.NDArray[np.uint8], xyz: npt.NDArray[np.float32]
) -> str | None:
    """What one object's returns are, of ``PASTE_KINDS``, or None."""
    if (classes == PERSON).any():
        return "person"
    if np.isin(semantic, _TWO_WHEELERS).all():
        return "two-wheeler"
    if np.isin(semantic, _FURNITURE).any() and np.isin(classes, (STATIC, FOLIAGE)).all():
        span = xyz[:, :2].max(axis=0) - xyz[:, :2].min(axis=0)
        if float(np.hypot(*span)) <= _FURNITURE_ACROSS_M:
            return "furniture"
    return None


def object_bank(
    scans: Sequence[LabelledScan], kind: str = "person", min_points: int = 15
) -> dict[str, list[Instance]]:
    """Every object of ``kind`` (one of ``PASTE_KINDS``) with at least ``min_points`` returns in ``scans``,
    by sensor (a pasted object must keep the beam pattern of the scan it joins)."""
    if kind not in PASTE_KINDS:
        raise ValueError(f"unknown kind {kind!r}: one of {', '.join(PASTE_KINDS)}")
    bank: dict[str, list[Instance]] = {}
    for s in scans:
        if s.instance is None:
            continue
        for uid in np.unique(s.instance[s.instance > 0]):
            on = np.flatnonzero(s.instance == uid)
            if len(on) < min_points:
                continue
            if _kind_of(s.semantic[on], s.classes[on], s.xyz[on]) == kind:
                bank.setdefault(s.sensor, []).append(Instance(s.xyz[on].copy(), s.semantic[on].copy()))
    return bank


def paste(
    xyz: npt.NDArray[np.float32],
    semantic: npt.NDArray[np.uint16],
    instances: Sequence[Instance],
    grid: ProjectionConfig,
    rng: np.random.Generator,
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.uint16]]:
    """The scan with ``instances`` set into it, each turned about the sensor's vertical axis by a random
    angle (PolarMix's rotate-pasting): a turn keeps every return's range and elevation, so the object is
    sampled as this sensor would see it there. What is nearer in a pixel hides what lies behind it: the
    scene's returns behind a pasted object are dropped, and so are the pasted returns behind the scene's."""
    if not instances:
        return xyz, semantic
    parts = []
    for inst in instances:
        a = rng.uniform(0.0, 2 * np.pi)
        c, s = np.cos(a), np.sin(a)
        q = inst.xyz.copy()
        q[:, :2] = inst.xyz[:, :2] @ np.array([[c, s], [-s, c]], np.float32)
        parts.append(q)
    new = np.concatenate(parts)
    new_semantic = np.concatenate([inst.semantic for inst in instances])
    w = grid.cols
    r_old = np.linalg.norm(xyz, axis=1)
    r_new = np.linalg.norm(new, axis=1)
    row, col, _ = pixel_of(xyz, grid)
    old_px = row.astype(np.int64) * w + col
    row, col, _ = pixel_of(new, grid)
    new_px = row.astype(np.int64) * w + col
    n_px = grid.height * w
    near_old = nearest_per_pixel(
        old_px, np.where(r_old >= MIN_RANGE_M, r_old, np.inf).astype(np.float32), n_px
    )
    near_new = nearest_per_pixel(new_px, r_new.astype(np.float32), n_px)
    keep_old = r_old <= near_new[old_px] + BEHIND_M
    keep_new = r_new <= near_old[new_px]
    out_xyz = np.concatenate([xyz[keep_old], new[keep_new]])
    out_semantic = np.concatenate([semantic[keep_old], new_semantic[keep_new]])
    return out_xyz, out_semantic


def _batch(
    model: RangeSegNet, scans: Sequence[tuple[npt.NDArray[np.float32], str]]
) -> tuple[torch.Tensor, torch.Tensor]:
    """Range images (B, 5, H, W) of scans of one sensor, and the slot of each of their returns (P,)."""
    projs = [project(xyz, range_grid(model.config, sensor)) for xyz, sensor in scans]
    shape = (len(projs), projs[0].rows, projs[0].cols)
    slots = [
        model.slots(pr.row, pr.col, pr.behind, shape, np.full(len(pr.row), b)) for b, pr in enumerate(projs)
    ]
    images = np.stack([pr.image for pr in projs])
    return torch.from_numpy(images), torch.from_numpy(np.concatenate(slots))


def class_weights(scans: Sequence[LabelledScan], power: float = 0.25) -> npt.NDArray[np.float32]:
    """Each class's share of the labelled returns to the minus ``power`` (0.25: the fourth root), scaled
    so that static is 1."""
    counts = np.zeros(N_CLASSES, np.float64)
    for s in scans:
        counts += np.bincount(s.classes[s.classes != IGNORE], minlength=N_CLASSES)[:N_CLASSES]
    share = np.maximum(counts / max(counts.sum(), 1.0), 1e-6)
    w = share**-power
    out: npt.NDArray[np.float32] = (w / w[0]).astype(np.float32)
    return out


def confusion(model: RangeSegNet, scans: Sequence[LabelledScan], batch: int = 4) -> npt.NDArray[np.int64]:
    """(N_CLASSES, N_CLASSES) counts of (true, predicted) over the labelled returns of ``scans``."""
    model.eval()
    conf = np.zeros((N_CLASSES, N_CLASSES), np.int64)
    by_sensor: dict[str, list[LabelledScan]] = {}
    for s in scans:
        by_sensor.setdefault(s.sensor, []).append(s)
    with torch.inference_mode():
        for group in by_sensor.values():
            for k in range(0, len(group), batch):
                part = group[k : k + batch]
                images, slots = _batch(model, [(s.xyz, s.sensor) for s in part])
                pred = model.labels(images, slots).numpy()
                conf += confusion_of(np.concatenate([s.classes for s in part]), pred)
    return conf


def confusion_of(truth: npt.NDArray[np.uint8], pred: npt.NDArray[np.uint8]) -> npt.NDArray[np.int64]:
    """(N_CLASSES, N_CLASSES) counts of (true, predicted) of (N,) classes; IGNORE returns not counted."""
    ok = truth != IGNORE
    t, p = truth[ok].astype(np.int64), pred[ok].astype(np.int64)
    out: npt.NDArray[np.int64] = np.bincount(t * N_CLASSES + p, minlength=N_CLASSES**2).reshape(
        N_CLASSES, N_CLASSES
    )
    return out


def iou(conf: npt.NDArray[np.int64]) -> npt.NDArray[np.float64]:
    """IoU per class of a confusion matrix (true rows, predicted columns); NaN where a class is absent."""
    tp = np.diag(conf).astype(np.float64)
    union = conf.sum(axis=0) + conf.sum(axis=1) - tp
    with np.errstate(invalid="ignore", divide="ignore"):
        out: npt.NDArray[np.float64] = np.where(union > 0, tp / union, np.nan)
    return out


def _with_pasted(
    scan: LabelledScan,
    banks: Sequence[tuple[dict[str, list[Instance]], int]],
    config: SegmenterConfig,
    rng: np.random.Generator,
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.uint16]]:
    """The scan's returns and SemanticKITTI classes with objects of each bank (of its sensor) pasted in:
    ``banks`` holds (bank, how many of it)."""
    picks: list[Instance] = []
    for bank, n in banks:
        pool = bank.get(scan.sensor, [])
        if n and pool:
            picks += [pool[k] for k in rng.integers(0, len(pool), n)]
    if not picks:
        return scan.xyz, scan.semantic
    return paste(scan.xyz, scan.semantic, picks, range_grid(config, scan.sensor), rng)


def _loss(
    logits: torch.Tensor, semantic: npt.NDArray[np.uint16], weights: torch.Tensor, cfg: SegmenterTrainConfig
) -> torch.Tensor:
    """Class-weighted cross-entropy over the returns (and the Lovasz-softmax beside it where asked); the
    thin static things and parked two-wheelers weigh ``cfg.thin_weight`` times their class."""
    target = torch.from_numpy(from_semantic_kitti(semantic).astype(np.int64))
    if cfg.thin_weight == 1.0:
        loss = F.cross_entropy(logits, target, weight=weights, ignore_index=IGNORE)
    else:
        ok = target != IGNORE
        w = weights[target.clamp(max=N_CLASSES - 1)] * ok
        thin = torch.from_numpy(np.isin(semantic & 0xFFFF, THIN))
        w = torch.where(thin, w * cfg.thin_weight, w)
        ce = F.cross_entropy(logits, target, reduction="none", ignore_index=IGNORE)
        loss = (ce * w).sum() / w.sum().clamp(min=1e-12)
    if cfg.lovasz > 0:
        loss = loss + cfg.lovasz * lovasz_softmax(logits, target, IGNORE)
    return loss


@reproducible
def train_segmenter(
    train: Sequence[LabelledScan],
    val: Sequence[LabelledScan],
    out_dir: str | Path,
    config: SegmenterTrainConfig | None = None,
    model_config: SegmenterConfig | None = None,
    progress: Callable[[int, int], None] | None = None,
    data: dict[str, Any] | None = None,
    init: RangeSegNet | None = None,
) -> dict[str, Any]:
    """Train a RangeSegNet; writes ``last.pt`` and ``best.pt`` in ``out_dir``; returns the best checkpoint
    dict (loadable by ``Segmenter.load``). ``init``: start from a copy of this network's weights (fine-tuning;
    its configuration stands, and ``model_config``, when given, must be the same)."""
    cfg = config or SegmenterTrainConfig()
    if not train:
        raise SegmenterTrainingError("no labelled scans to train on")
    if init is not None:
        if not any(isinstance(m, torch.nn.BatchNorm2d) for m in init.modules()):
            raise SegmenterTrainingError(
                "the network to start from has its batch norms folded for inference (Segmenter.model): "
                "start from read_network's"
            )
        if model_config is not None and model_config != init.config:
            raise SegmenterTrainingError(
                f"the network to start from is configured {init.config.to_dict()}, not "
                f"{model_config.to_dict()}"
            )
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    if init is not None:
        model = copy.deepcopy(init).train()
    else:
        model = RangeSegNet(model_config or SegmenterConfig())
    weights = torch.from_numpy(class_weights(train, cfg.weight_power))
    counts = {
        "person": cfg.paste_people,
        "two-wheeler": cfg.paste_two_wheelers,
        "furniture": cfg.paste_furniture,
    }
    banks = [(object_bank(train, kind) if n else {}, n) for kind, n in counts.items()]
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    by_sensor: dict[str, list[int]] = {}
    for k, s in enumerate(train):
        by_sensor.setdefault(s.sensor, []).append(k)
    steps = sum(-(-len(v) // cfg.batch) for v in by_sensor.values())
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, cfg.lr, total_steps=cfg.epochs * steps, pct_start=0.1)
    history: list[dict[str, Any]] = []
    best: dict[str, Any] | None = None
    for epoch in range(cfg.epochs):
        rng = np.random.default_rng([cfg.seed, epoch])
        torch.manual_seed(cfg.seed * 1000 + epoch)
        t0 = time.perf_counter()
        batches = [
            idx[k : k + cfg.batch]
            for v in by_sensor.values()
            for idx in [list(rng.permutation(v))]
            for k in range(0, len(idx), cfg.batch)
        ]
        batches = [batches[i] for i in rng.permutation(len(batches))]
        model.train()
        losses = []
        for step, b in enumerate(batches):
            scenes = [_with_pasted(train[i], banks, model.config, rng) for i in b]
            views = [augment(xyz, train[i].sensor, cfg, rng) for (xyz, _), i in zip(scenes, b, strict=True)]
            images, slots = _batch(model, [(v[0], train[i].sensor) for v, i in zip(views, b, strict=True)])
            semantic = np.concatenate([sem[v[1]] for v, (_, sem) in zip(views, scenes, strict=True)])
            loss = _loss(model(images, slots), semantic, weights, cfg)
            opt.zero_grad()
            loss.backward()  # type: ignore[no-untyped-call]
            opt.step()
            sched.step()
            losses.append(float(loss.detach()))
            if progress is not None:
                progress(epoch * len(batches) + step + 1, cfg.epochs * len(batches))
        conf = confusion(model, val) if val else np.zeros((N_CLASSES, N_CLASSES), np.int64)
        per_class = iou(conf)
        score = float(np.nanmean(per_class[1:])) if val else float("nan")
        history.append(
            {
                "epoch": epoch + 1,
                "loss": float(np.mean(losses)),
                "val_iou": [float(v) for v in per_class],
                "val_score": score,
                "seconds": time.perf_counter() - t0,
            }
        )
        log.info("epoch %d: loss %.4f, val IoU %s", epoch + 1, history[-1]["loss"], np.round(per_class, 3))
        ckpt = segmenter_checkpoint(
            model,
            training=cfg.model_dump(mode="json"),
            data={"train_scans": len(train), "val_scans": len(val), **(data or {})},
            class_weights=[float(w) for w in weights],
            history=history,
            epoch=epoch + 1,
            metrics={"val_iou": history[-1]["val_iou"], "val_score": score},
        )
        if best is None or not score <= best["metrics"]["val_score"]:  # NaN (no validation): the latest
            best = ckpt
            torch.save(ckpt, out / "best.pt")
        torch.save(ckpt, out / "last.pt")
    assert best is not None
    return best
