"""Losses against values computed by hand."""

import math

import pytest
import torch

from poleimage.training.losses import NTXent, SiameseBCE, lovasz_softmax


def test_ntxent_of_two_pairs_matches_the_formula() -> None:
    # unit vectors: a0, a1 one pole (cos 0.8), b0, b1 another (cos 0.6); a-b cosines below
    z = torch.tensor([[1.0, 0.0], [0.8, 0.6], [0.0, 1.0], [-0.6, 0.8]])
    labels = torch.tensor([0, 0, 1, 1])
    t = 0.5
    s = z @ z.T
    expected = 0.0
    for i, p in [(0, 1), (1, 0), (2, 3), (3, 2)]:
        others = [j for j in range(4) if j != i]
        expected += -math.log(math.exp(s[i, p] / t) / sum(math.exp(s[i, j] / t) for j in others))
    assert NTXent(t)(z, labels).item() == pytest.approx(expected / 4, rel=1e-6)


def test_ntxent_with_three_views_averages_over_the_positives() -> None:
    z = torch.nn.functional.normalize(torch.tensor([[1.0, 0.1], [1.0, -0.1], [0.9, 0.0], [0.0, 1.0]]), dim=1)
    labels = torch.tensor([7, 7, 7, 3])
    t = 0.1
    s = z @ z.T / t
    per = []
    for i in range(3):
        denom = torch.logsumexp(torch.cat([s[i, :i], s[i, i + 1 :]]), dim=0)
        per.append(-sum(s[i, p] - denom for p in range(3) if p != i) / 2)
    # anchor 3 has no positive and is left out
    assert NTXent(t)(z, labels).item() == pytest.approx(float(sum(per) / 3), rel=1e-6)


def test_siamese_bce_on_one_positive_and_one_negative() -> None:
    z = torch.tensor([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    labels = torch.tensor([0, 0, 1])
    loss = SiameseBCE(scale=2.0, bias=-1.0)
    torch.manual_seed(0)
    value = loss(z, labels).item()
    # one positive pair (cos 1): -log sigmoid(2 - 1); one of two negatives (cos 0): -log(1 - sigmoid(-1))

    def sig(x: float) -> float:
        return 1 / (1 + math.exp(-x))

    expected = (-math.log(sig(1.0)) - math.log(1 - sig(-1.0))) / 2
    assert value == pytest.approx(expected, rel=1e-6)


def test_a_batch_without_a_positive_pair_is_refused() -> None:
    with pytest.raises(ValueError, match="no positive pair"):
        NTXent()(torch.eye(3), torch.tensor([0, 1, 2]))
    with pytest.raises(ValueError, match="labels must be"):
        NTXent()(torch.eye(3), torch.tensor([0, 0]))


def test_lovasz_softmax_by_hand() -> None:
    # one return per class, all probabilities equal (1/4): each class's sorted errors are its own 3/4 and
    # the others' 1/4; the Lovasz extension of its Jaccard loss gives 3/4 * 1 + 1/4 * 0 + ... = 3/4
    target = torch.tensor([0, 1, 2, 3, 255])
    assert float(lovasz_softmax(torch.zeros(5, 4), target, 255)) == pytest.approx(0.75)
    sure = torch.full((5, 4), -20.0)
    sure[torch.arange(5), torch.tensor([0, 1, 2, 3, 0])] = 20.0
    assert float(lovasz_softmax(sure, target, 255)) == pytest.approx(0.0, abs=1e-6)
    # a class absent from the target does not count; a wrong class present costs its IoU
    two = torch.tensor([0, 0, 1])
    logits = torch.full((3, 4), -20.0)
    logits[0, 0] = logits[1, 1] = logits[2, 1] = 20.0  # the second return of class 0 called 1
    # class 0: IoU 1/2 -> loss 1/2; class 1: IoU 1/2 -> loss 1/2; classes 2, 3 absent
    assert float(lovasz_softmax(logits, two)) == pytest.approx(0.5, abs=1e-6)
    assert float(lovasz_softmax(torch.zeros(2, 4), torch.tensor([255, 255]), 255)) == 0.0
