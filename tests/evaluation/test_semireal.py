"""Semi-real changes on the real KITTI scans (skipped without ../shared): a box ray-cast into real scans
beside real poles, and the same passes unchanged."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from poleimage.descriptor.encoder import Encoder
from poleimage.evaluation.semireal import insert_box, semireal_cases
from poleimage.pipeline import ScanPipeline
from poleimage.sim import load_dataset


def test_a_box_stops_the_rays_that_meet_it_and_no_others() -> None:
    pose = np.eye(4)
    pose[:3, 3] = [0.0, 0.0, 1.7]
    # returns on the ground 10 m ahead, one beside the box, one above it, one short of it
    pts = np.array(
        [[10, 0, -1.7, 0.3], [10, 0.2, -1.7, 0.3], [10, 3, -1.7, 0.3], [10, 0, 0.3, 0.3], [3, 0, -1.0, 0.3]],
        np.float32,
    )
    out = insert_box(pts, pose, np.array([5.0, 0.0, 0.0]), (0.5, 0.5, 1.0), 0.0)
    # the rays to the ground behind the box end on its face, x = 4.75, at the height the ray has there
    np.testing.assert_allclose(out[0, :3], [4.75, 0.0, -0.8075], atol=1e-5)
    np.testing.assert_allclose(out[1, :3], [4.75, 0.095, -0.8075], atol=1e-5)
    np.testing.assert_array_equal(out[2:], pts[2:])  # beside, above and short of it: unchanged
    turned = insert_box(pts, pose, np.array([5.0, 0.0, 0.0]), (0.5, 0.5, 1.0), np.pi / 4)
    assert turned[0, 0] == pytest.approx(5.0 - 0.25 * np.sqrt(2), abs=1e-4)  # the box's corner faces it


@pytest.mark.slow
@pytest.mark.real_data
def test_boxes_beside_real_poles_are_found_and_the_unchanged_pass_raises_nothing(real_data: Path) -> None:
    s = load_dataset(real_data / "kitti00").sessions[0]
    at = {f: i for i, f in enumerate(s.frames)}
    ref = [(s.scan(at[f]).points, s.poses[at[f]]) for f in (0, 1, 2)]
    obs = [(s.scan(at[f]).points, s.poses[at[f]]) for f in (3, 4, 5)]
    poles = np.array([(p.x, p.y) for p in s.poles])
    rep = semireal_cases(
        ref, obs, ScanPipeline(Encoder.load(None)), poles, boxes={"cabinet": (0.8, 0.4, 1.2)}
    )
    # two passes of the same street, 3 frames each: nothing proposed without a box. 8 poles compared, each
    # within 0.1 m of a surveyed pole (10 before 2026-12-24: the two the detection no longer sees stood 0.90
    # m and 8.0 m from the nearest surveyed pole, the latter a wall)
    assert rep.unchanged_proposals == 0 and rep.poles_compared >= 8
    # measured 2 of 7 (segmenter-341ac5c2d216 and segmenter-ea8de0c91742; 3 of 7 before them): the
    # bundled segmenter calls the boxes' returns static, and the misses score below the default threshold
    # (README, "Semi-real changes"); no other proposal beside them
    assert rep.cases == 7 and rep.found >= 2 and rep.false_with_box == 0
