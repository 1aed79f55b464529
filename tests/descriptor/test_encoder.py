"""The IrisEncoder, its checkpoints and the Encoder that serves it."""

from pathlib import Path

import numpy as np
import pytest
import torch

from poleimage.descriptor.encoder import CheckpointError, Encoder, make_checkpoint, read_checkpoint
from poleimage.descriptor.model import EncoderConfig, IrisEncoder
from poleimage.errors import PoleImageError


def _images(n: int, seed: int = 0) -> np.ndarray:
    return (np.random.default_rng(seed).random((n, 80, 360)) < 0.03).astype(np.uint8)


def test_encoder_gives_unit_descriptors_of_the_configured_size() -> None:
    model = IrisEncoder(EncoderConfig())
    assert model.n_params() <= 1_000_000
    enc = Encoder(model)
    d = enc.encode(_images(5))
    assert d.shape == (5, 128) and d.dtype == np.float32
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-5)


def test_any_roll_changes_the_descriptor_by_under_1_percent_of_the_distance_between_poles() -> None:
    torch.manual_seed(1)
    enc = Encoder(IrisEncoder(EncoderConfig()))
    imgs = _images(12, seed=5)
    d0 = enc.encode(imgs)
    between = np.linalg.norm(d0[:, None] - d0[None], axis=2)[np.triu_indices(len(d0), 1)]
    rolled = np.concatenate([np.roll(imgs[:3], s, axis=2) for s in range(360)])  # every roll of 3 images
    change = np.linalg.norm(enc.encode(rolled).reshape(360, 3, -1) - d0[None, :3], axis=2)
    assert change.max() < 0.01 * np.median(between)


def test_checkpoint_round_trip_rebuilds_the_same_encoder(tmp_path: Path) -> None:
    torch.manual_seed(3)
    model = IrisEncoder(EncoderConfig(channels=(8, 16, 32)))
    path = tmp_path / "m.pt"
    torch.save(make_checkpoint(model, metrics={"val_recall1": 0.5}), path)
    enc = Encoder.load(path)
    assert enc.config == model.config
    assert enc.meta["metrics"] == {"val_recall1": 0.5}
    assert np.array_equal(enc.encode(_images(3)), Encoder(model).encode(_images(3)))
    assert enc.version == Encoder.load(path).version


def test_bad_checkpoints_raise(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match="no such"):
        read_checkpoint(tmp_path / "missing.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a readable"):
        read_checkpoint(tmp_path / "junk.pt")
    torch.save({"format_version": 99}, tmp_path / "future.pt")
    with pytest.raises(CheckpointError, match="format 99"):
        read_checkpoint(tmp_path / "future.pt")


def test_images_of_the_wrong_shape_raise() -> None:
    with pytest.raises(PoleImageError, match="images must be"):
        Encoder(IrisEncoder(EncoderConfig())).encode(np.zeros((2, 40, 360), np.uint8))
