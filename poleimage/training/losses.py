"""Losses on a batch of descriptors with track labels, each a small class with one job.

``PairLoss`` checks the shapes once; ``NTXent`` is the contrastive loss (SimCLR's NT-Xent; with more than two
views of a label, the multi-positive form of Khosla et al.'s SupCon), ``SiameseBCE`` the supervised one
(balanced positive and negative pairs, binary cross-entropy on the cosine similarity).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F  # noqa: N812


class PairLoss(nn.Module):
    """Base: ``forward(embeddings (N, D), labels (N,))`` validates, then calls ``compute``."""

    def forward(self, embeddings: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
        if embeddings.ndim != 2:
            raise ValueError(f"embeddings must be (N, D), got {tuple(embeddings.shape)}")
        if labels.ndim != 1 or labels.shape[0] != embeddings.shape[0]:
            raise ValueError(f"labels must be ({embeddings.shape[0]},), got {tuple(labels.shape)}")
        same = labels[:, None] == labels[None, :]
        same.fill_diagonal_(False)
        if not bool(same.any()):
            raise ValueError("the batch holds no positive pair: every label once")
        return self.compute(F.normalize(embeddings, dim=1), labels, same)

    def compute(self, z: torch.Tensor, labels: torch.Tensor, same: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError


class NTXent(PairLoss):
    """-mean over anchors and their positives of log softmax(sim / T) over every other item of the batch."""

    def __init__(self, temperature: float = 0.07) -> None:
        super().__init__()
        if temperature <= 0:
            raise ValueError("temperature must be positive")
        self.temperature = temperature

    def compute(self, z: torch.Tensor, labels: torch.Tensor, same: torch.Tensor) -> torch.Tensor:
        logits = z @ z.T / self.temperature  # (N, N)
        self_mask = torch.eye(len(z), dtype=torch.bool, device=z.device)
        logits = logits.masked_fill(self_mask, float("-inf"))
        log_prob = logits - torch.logsumexp(logits, dim=1, keepdim=True)
        has_pos = same.any(dim=1)
        pos_log_prob = torch.where(same, log_prob, torch.zeros_like(log_prob)).sum(dim=1)
        per_anchor = -pos_log_prob[has_pos] / same[has_pos].sum(dim=1)
        return per_anchor.mean()


class SiameseBCE(PairLoss):
    """BCE of ``sigmoid(scale * cos + bias)`` (both learnt) on every positive pair and as many negative
    pairs, drawn at random, or the most similar ones when ``hard``."""

    def __init__(self, hard: bool = False, scale: float = 10.0, bias: float = -5.0) -> None:
        super().__init__()
        self.hard = hard
        self.scale = nn.Parameter(torch.tensor(scale))
        self.bias = nn.Parameter(torch.tensor(bias))

    def compute(self, z: torch.Tensor, labels: torch.Tensor, same: torch.Tensor) -> torch.Tensor:
        cos = z @ z.T
        upper = torch.triu(torch.ones_like(same), diagonal=1)
        pos = cos[same & upper]
        neg_all = cos[~same & upper]  # upper excludes the diagonal
        n = min(len(pos), len(neg_all))  # balanced 1:1
        pos = pos[torch.randperm(len(pos), device=z.device)[:n]]
        if self.hard:
            neg = torch.topk(neg_all, n).values
        else:
            neg = neg_all[torch.randperm(len(neg_all), device=z.device)[:n]]
        logits = self.scale * torch.cat([pos, neg]) + self.bias
        target = torch.cat([torch.ones(n), torch.zeros(n)]).to(logits)
        return F.binary_cross_entropy_with_logits(logits, target)


def lovasz_softmax(logits: torch.Tensor, target: torch.Tensor, ignore_index: int = -100) -> torch.Tensor:
    """The Lovasz-softmax loss (Berman et al., CVPR 2018; SalsaNext trains with it beside the weighted
    cross-entropy): a convex surrogate of 1 - IoU per class, averaged over the classes present in
    ``target``, so a rare class counts as much as a common one without weights that make it claim others.
    logits: (P, K); target: (P,) class indices, ``ignore_index`` left out."""
    keep = target != ignore_index
    probs, labels = F.softmax(logits[keep], dim=1), target[keep]
    losses = []
    for c in range(probs.shape[1]):
        fg = (labels == c).to(probs.dtype)
        if not bool(fg.any()):
            continue
        errors = (fg - probs[:, c]).abs()
        errors, order = torch.sort(errors, descending=True)
        fg = fg[order]
        # the gradient of the Lovasz extension of the Jaccard loss at the sorted errors
        gts = fg.sum()
        jaccard = 1.0 - (gts - fg.cumsum(0)) / (gts + (1.0 - fg).cumsum(0))
        jaccard = torch.cat([jaccard[:1], jaccard[1:] - jaccard[:-1]])
        losses.append(torch.dot(errors, jaccard))
    if not losses:
        return logits.sum() * 0.0
    return torch.stack(losses).mean()
