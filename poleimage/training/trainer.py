"""Training the IrisEncoder on tracked observations: contrastive (NT-Xent) or supervised (siamese BCE).

A batch holds ``batch_tracks`` tracks and ``views`` observations of each (a view may be the track's pass
image), rolled by a random bearing (a scan's heading may be unknown) and with some occupied cells dropped.
Two tracks closer than ``exclusion_m`` in the world never share a batch: they may be one pole (seen in two
sessions, or a track broken in two), which the batch would otherwise call a negative. The split into
training and validation is by place (tiles of ``tile_m``), so no pole is on both sides.

Each epoch ends with a checkpoint (``last.pt``: weights, optimiser, epoch, history), from which ``train``
resumes; the best epoch by validation Recall@1 within sessions is kept as ``best.pt``. Recall@1 across
sessions (observations of the other sessions against the pass images of one, matched by place from the poses
alone) is recorded beside it.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
import torch
from pydantic import BaseModel, ConfigDict, Field
from scipy import sparse
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from poleimage.descriptor.encoder import make_checkpoint, read_checkpoint
from poleimage.descriptor.model import EncoderConfig, IrisEncoder
from poleimage.errors import PoleImageError
from poleimage.training.losses import NTXent, PairLoss, SiameseBCE
from poleimage.training.reproducible import reproducible
from poleimage.training.tracking import Observations

log = logging.getLogger(__name__)


class TrainConfig(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    loss: Literal["contrastive", "supervised"] = "contrastive"
    epochs: int = Field(30, ge=1)
    lr: float = Field(1e-3, gt=0.0)
    temperature: float = Field(0.07, gt=0.0, description="NT-Xent temperature")
    batch_tracks: int = Field(64, ge=2, description="tracks per batch")
    views: int = Field(2, ge=2, description="observations of each track per batch (positives)")
    steps_per_epoch: int | None = Field(None, ge=1, description="default: one pass over the tracks")
    pass_view: float = Field(
        0.5, ge=0.0, le=1.0, description="chance that a track's first view is its pass image"
    )
    hard_negatives: bool = Field(False, description="batches of look-alike tracks (mined each epoch)")
    link_sessions: bool = Field(False, description="tracks of different sessions at one place are one")
    link_sensors: bool = Field(
        False,
        description="tracks at one place on one drive seen by different sensors are one (the parts of "
        "Observations.concat(same_world=True)); a view of each is drawn from another sensor's track",
    )
    roll: bool = Field(True, description="roll each view by a random bearing")
    drop_cells: float = Field(0.1, ge=0.0, lt=1.0, description="share of occupied cells dropped per view")
    exclusion_m: float = Field(1.5, ge=0.0, description="tracks this close never share a batch")
    val_share: float = Field(0.15, ge=0.0, lt=1.0)
    tile_m: float = Field(50.0, gt=0.0, description="the split is by tiles of this size")
    seed: int = 0
    threads: int = Field(2, ge=1)


class TrainingError(PoleImageError):
    """Training cannot start: too little data, or a checkpoint that does not fit."""


def split_tracks(obs: Observations, cfg: TrainConfig) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Track indices for training and validation, split by place (a tile hashed with the seed)."""
    tiles = np.floor(obs.track_xy / cfg.tile_m).astype(np.int64)
    h = (tiles[:, 0] * 73856093) ^ (tiles[:, 1] * 19349663) ^ (cfg.seed * 83492791)
    u = (h % 10007) / 10007.0
    val = u < cfg.val_share
    return np.flatnonzero(~val), np.flatnonzero(val)


def link_tracks(obs: Observations, radius_m: float, across_sensors: bool = False) -> npt.NDArray[np.int64]:
    """A label per track: tracks within ``radius_m`` of each other share one (single link): of any session,
    or with ``across_sensors`` only tracks of one drive seen by different sensors (sessions named
    ``source:drive`` by ``Observations.concat``, the same drive in different sources)."""
    n = obs.n_tracks
    pairs = cKDTree(obs.track_xy).query_pairs(radius_m, output_type="ndarray").reshape(-1, 2)
    if across_sensors:
        named = [s.rsplit(":", 1) if ":" in s else ["", s] for s in obs.sessions]
        source = np.array([n[0] for n in named])[obs.track_session]
        drive = np.array([n[1] for n in named])[obs.track_session]
        a, b = pairs[:, 0], pairs[:, 1]
        pairs = pairs[(source[a] != source[b]) & (drive[a] == drive[b])]
    graph = sparse.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    return np.asarray(labels, np.int64)


class _Sampler:
    """Batches of (views, labels) drawn from tracks."""

    def __init__(self, obs: Observations, tracks: npt.NDArray[np.int64], cfg: TrainConfig) -> None:
        self.obs, self.cfg = obs, cfg
        if cfg.link_sessions or cfg.link_sensors:
            self.label = link_tracks(obs, cfg.exclusion_m, across_sensors=not cfg.link_sessions)
        else:
            self.label = np.arange(obs.n_tracks)
        by_label: dict[int, list[int]] = {}
        for t in tracks:
            by_label.setdefault(int(self.label[t]), []).append(int(t))
        self.obs_of = {int(t): obs.by_track[int(t)] for t in tracks}
        # a unit of sampling: a label with its observations (pooled over its tracks)
        self.units = [
            (lab, np.concatenate([self.obs_of[t] for t in ts]), ts)
            for lab, ts in by_label.items()
            if sum(len(self.obs_of[t]) for t in ts) + (1 if cfg.pass_view > 0 else 0) >= 2
        ]
        self.unit_xy = np.array([obs.track_xy[u[2]].mean(axis=0) for u in self.units]).reshape(-1, 2)
        if len(self.units) < 2:
            raise TrainingError(
                f"too few tracks to train on: {len(self.units)} with two or more observations"
            )

    def steps(self) -> int:
        return self.cfg.steps_per_epoch or max(1, len(self.units) // self.cfg.batch_tracks)

    def batches(
        self, rng: np.random.Generator, order: npt.NDArray[np.int64] | None = None
    ) -> list[list[int]]:
        """Unit indices per batch, filled from ``order`` (look-alikes adjacent) or a random order."""
        cfg = self.cfg
        queue = list(order) if order is not None else list(rng.permutation(len(self.units)))
        out: list[list[int]] = []
        while queue and len(out) < self.steps():
            batch: list[int] = []
            rest: list[int] = []
            for u in queue:
                if len(batch) == cfg.batch_tracks:
                    rest.append(u)
                    continue
                if batch and cfg.exclusion_m > 0:
                    d = np.hypot(*(self.unit_xy[batch] - self.unit_xy[u]).T)
                    if d.min() < cfg.exclusion_m:
                        rest.append(u)
                        continue
                batch.append(u)
            if len(batch) < 2:
                break
            out.append(batch)
            queue = rest
            if not queue and len(out) < self.steps():
                queue = list(rng.permutation(len(self.units)))
        return out

    def _across(self, ts: list[int], rng: np.random.Generator) -> list[npt.NDArray[np.uint8]]:
        """Views of a unit of several linked tracks, each from another track while there are tracks enough
        (a pole seen by two sensors: one view of each), the first its track's pass image at ``pass_view``."""
        cfg, obs = self.cfg, self.obs
        order = rng.permutation(ts)
        picks: list[npt.NDArray[np.uint8]] = []
        for k in range(cfg.views):
            t = int(order[k % len(order)])
            if k == 0 and cfg.pass_view > 0 and rng.random() < cfg.pass_view:
                picks.append(obs.track_images[t])
            else:
                picks.append(obs.obs_images[int(rng.choice(self.obs_of[t]))])
        return picks

    def views(self, batch: list[int], rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        cfg, obs = self.cfg, self.obs
        imgs: list[npt.NDArray[np.uint8]] = []
        labels: list[int] = []
        for u in batch:
            lab, o_idx, ts = self.units[u]
            if cfg.link_sensors and not cfg.link_sessions and len(ts) > 1:
                picks = self._across(ts, rng)
            else:
                picks = []
                if cfg.pass_view > 0 and rng.random() < cfg.pass_view:
                    picks.append(obs.track_images[int(rng.choice(ts))])
                need = cfg.views - len(picks)
                chosen = rng.choice(o_idx, size=need, replace=len(o_idx) < need)
                picks.extend(obs.obs_images[chosen])
            imgs.extend(picks)
            labels.extend([lab] * len(picks))
        x = np.stack(imgs).astype(np.float32)  # (B * views, rows, cols)
        if cfg.drop_cells > 0:
            x *= rng.random(x.shape, dtype=np.float32) >= cfg.drop_cells
        if cfg.roll:
            shifts = rng.integers(0, x.shape[2], size=len(x))
            cols = (np.arange(x.shape[2])[None, :] - shifts[:, None]) % x.shape[2]
            x = np.take_along_axis(x, cols[:, None, :], axis=2)
        return torch.from_numpy(x)[:, None], torch.tensor(labels)


def embed(model: IrisEncoder, images: npt.NDArray[np.uint8], batch: int = 256) -> npt.NDArray[np.float32]:
    """Descriptors of (M, rows, cols) images with the model in eval mode (restored afterwards)."""
    was = model.training
    model.eval()
    out = model.embed(images, batch)
    model.train(was)
    return out


def validation_recall(
    model: IrisEncoder, obs: Observations, tracks: npt.NDArray[np.int64], seed: int
) -> float:
    """Recall@1 among validation tracks: one observation of each against another of each."""
    rng = np.random.default_rng(seed)
    a_idx, b_idx = [], []
    for t in tracks:
        o = obs.by_track[int(t)]
        if len(o) >= 2:
            a, b = rng.choice(o, 2, replace=False)
            a_idx.append(a)
            b_idx.append(b)
    if len(a_idx) < 2:
        return float("nan")
    qa = embed(model, obs.obs_images[a_idx])
    db = embed(model, obs.obs_images[b_idx])
    d = np.linalg.norm(qa[:, None] - db[None], axis=2)
    return float(np.mean(np.argmin(d, axis=1) == np.arange(len(a_idx))))


def cross_session_recall(
    model: IrisEncoder, obs: Observations, tracks: npt.NDArray[np.int64], seed: int, radius_m: float = 1.0
) -> float:
    """Recall@1 across sessions among validation tracks, matched by place alone (the poses): one observation
    of each track of the other sessions against the pass images of the session with the most tracks."""
    if len(tracks) == 0:
        return float("nan")
    sess = obs.track_session[tracks]
    s0 = int(np.bincount(sess).argmax())
    db = tracks[sess == s0]
    others = tracks[sess != s0]
    if len(db) < 2 or len(others) == 0:
        return float("nan")
    tree = cKDTree(obs.track_xy[db])
    dist, near = tree.query(obs.track_xy[others])
    rng = np.random.default_rng(seed)
    q_idx, truth = [], []
    for t, d, k in zip(others, dist, near, strict=True):
        o = obs.by_track[int(t)]
        if d < radius_m and len(o):
            q_idx.append(int(rng.choice(o)))
            truth.append(int(k))
    if not q_idx:
        return float("nan")
    zq = embed(model, obs.obs_images[q_idx])
    zd = embed(model, obs.track_images[db])
    dm = np.linalg.norm(zq[:, None] - zd[None], axis=2)
    true_d = dm[np.arange(len(truth)), truth]
    return float(np.mean((dm <= true_d[:, None]).sum(axis=1) == 1))


def _loss(cfg: TrainConfig) -> PairLoss:
    if cfg.loss == "contrastive":
        return NTXent(cfg.temperature)
    return SiameseBCE(hard=cfg.hard_negatives)


@reproducible
def train(
    obs: Observations,
    out_dir: str | Path,
    config: TrainConfig | None = None,
    model_config: EncoderConfig | None = None,
    resume: bool = False,
    progress: Callable[[int, int, dict[str, float]], None] | None = None,
) -> dict[str, Any]:
    """Train an encoder on ``obs``; writes ``last.pt`` and ``best.pt`` in ``out_dir``; returns the best
    checkpoint dict. ``resume`` continues from ``out_dir/last.pt`` (the same config; more epochs may be
    asked for)."""
    cfg = config or TrainConfig()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    train_t, val_t = split_tracks(obs, cfg)
    sampler = _Sampler(obs, train_t, cfg)
    model = IrisEncoder(model_config or EncoderConfig())
    loss_fn = _loss(cfg)
    opt = torch.optim.Adam(list(model.parameters()) + list(loss_fn.parameters()), lr=cfg.lr)
    history: list[dict[str, float]] = []
    start = 0
    best: dict[str, Any] | None = None
    if resume and (out / "last.pt").exists():
        ckpt = read_checkpoint(out / "last.pt")
        same = {k: v for k, v in ckpt["training"].items() if k != "epochs"}
        if same != cfg.model_dump(mode="json", exclude={"epochs"}):
            raise TrainingError(f"{out / 'last.pt'} was trained with another config: cannot resume")
        model.load_state_dict(ckpt["state_dict"])
        loss_fn.load_state_dict(ckpt["loss_state"])
        opt.load_state_dict(ckpt["optimizer"])
        history, start = list(ckpt["history"]), int(ckpt["epoch"])
        if (out / "best.pt").exists():
            best = read_checkpoint(out / "best.pt")
        log.info("resuming after epoch %d", start)
    data = {
        "source": obs.source,
        "sessions": obs.sessions,
        "observations": len(obs),
        "tracks": obs.n_tracks,
        "train_units": len(sampler.units),
        "val_tracks": len(val_t),
    }
    for epoch in range(start, cfg.epochs):
        rng = np.random.default_rng([cfg.seed, epoch])
        torch.manual_seed(cfg.seed * 1000 + epoch)
        t0 = time.perf_counter()
        order = _lookalike_order(model, sampler, rng) if cfg.hard_negatives else None
        model.train()
        losses = []
        batches = sampler.batches(rng, order)
        for k, batch in enumerate(batches):
            x, y = sampler.views(batch, rng)
            loss = loss_fn(model(x), y)
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(float(loss.detach()))
            if progress is not None:
                progress(epoch * len(batches) + k + 1, cfg.epochs * len(batches), {"loss": losses[-1]})
        within = validation_recall(model, obs, val_t, cfg.seed)
        cross = cross_session_recall(model, obs, val_t, cfg.seed)
        # selecting by the cross-session figure instead picked epoch 17 of the default run, and did no
        # better on the held-out city (README): it is recorded, the within-session figure selects
        rec = within
        history.append(
            {
                "epoch": epoch + 1,
                "loss": float(np.mean(losses)),
                "val_recall1": rec,
                "val_within_recall1": within,
                "val_cross_recall1": cross,
                "seconds": time.perf_counter() - t0,
            }
        )
        log.info("epoch %d: loss %.4f, val R@1 %.3f", epoch + 1, history[-1]["loss"], rec)
        meta = {
            "training": cfg.model_dump(mode="json"),
            "data": data,
            "history": history,
            "epoch": epoch + 1,
            "metrics": {
                "val_recall1": rec,
                "val_within_recall1": within,
                "val_cross_recall1": cross,
                "loss": history[-1]["loss"],
            },
        }
        ckpt = make_checkpoint(model, **meta)
        if best is None or not (
            rec <= best["metrics"]["val_recall1"]
        ):  # NaN (no validation) keeps the latest
            best = ckpt
            torch.save(ckpt, out / "best.pt")
        torch.save(
            {**ckpt, "optimizer": opt.state_dict(), "loss_state": loss_fn.state_dict()}, out / "last.pt"
        )
    assert best is not None
    return best


def _lookalike_order(
    model: IrisEncoder, sampler: _Sampler, rng: np.random.Generator
) -> npt.NDArray[np.int64]:
    """Units ordered so that look-alikes are adjacent: a random unit, then its nearest neighbours in the
    current embedding, and so on (hard negatives for the batches filled in this order)."""
    first = np.array([u[1][0] for u in sampler.units])
    z = embed(model, sampler.obs.obs_images[first])
    left = np.ones(len(z), bool)
    order: list[int] = []
    k = sampler.cfg.batch_tracks
    while left.any():
        seed = int(rng.choice(np.flatnonzero(left)))
        d = np.linalg.norm(z - z[seed], axis=1)
        d[~left] = np.inf
        near = np.argsort(d)[:k]
        near = near[np.isfinite(d[near])]
        order.extend(int(i) for i in near)
        left[near] = False
    return np.array(order, np.int64)
