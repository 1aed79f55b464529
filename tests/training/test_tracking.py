"""Tracking poles across a pass of the small simulated town."""

from pathlib import Path

import numpy as np
import pytest

from poleimage.errors import DatasetError
from poleimage.sim import Dataset
from poleimage.training.tracking import Observations, collect, continued
from poleimage.training.trainer import TrainConfig, _Sampler, link_tracks


def test_tracks_follow_one_pole_each(
    small_dataset: Dataset, small_observations: Observations, tmp_path: Path
) -> None:
    obs = small_observations  # collect(small_dataset, workers=1)
    assert len(obs) > 500 and obs.n_tracks > 100
    # every observation's nearest ground-truth pole; a track should hold one pole only
    purity = []
    for t in range(obs.n_tracks):
        o = np.flatnonzero(obs.obs_track == t)
        s = small_dataset.sessions[int(obs.track_session[t])]
        gxy = np.array([[p.x, p.y] for p in s.poles])
        nearest = np.argmin(np.linalg.norm(obs.obs_xy[o][:, None] - gxy[None], axis=2), axis=1)
        purity.append(np.bincount(nearest).max() / len(o))
    assert np.mean(purity) > 0.98
    assert (obs.track_gt >= 0).mean() > 0.7
    # the pass image holds every cell any of its observations saw
    t = int(np.argmax(obs.track_count))
    assert np.array_equal(obs.track_images[t], obs.obs_images[obs.obs_track == t].max(axis=0))
    obs.save(tmp_path / "o.npz")
    back = Observations.load(tmp_path / "o.npz")
    assert np.array_equal(back.obs_images, obs.obs_images) and back.sessions == obs.sessions


def test_a_detection_far_from_every_track_leaves_the_near_one_its_nearest_track() -> None:
    # two tracks a metre apart; a detection 0.4 m from the first and 0.6 m from the second, and one 10 m
    # away: had the far pair's distance counted, the near detection would have gone to the second track
    centres = np.array([[0.0, 0.0], [1.0, 0.0]])
    xy = np.array([[0.4, 0.0], [-10.0, 0.0]])
    assert continued(xy, centres, 0.7).tolist() == [0, -1]
    # one-to-one: of two detections near one track, the nearer continues it, the other the next within reach
    assert continued(np.array([[0.5, 0.0], [0.1, 0.0]]), centres, 0.7).tolist() == [1, 0]
    assert continued(np.array([[0.3, 0.0], [0.1, 0.0]]), centres[:1], 0.7).tolist() == [-1, 0]
    assert continued(np.zeros((0, 2)), centres, 0.7).tolist() == []
    assert continued(xy, np.zeros((0, 2)), 0.7).tolist() == [-1, -1]


def test_concatenated_observations_keep_parts_apart(small_dataset: Dataset) -> None:
    obs = collect(small_dataset, sessions=[0], every=4, workers=1)
    both = Observations.concat([obs, obs])
    assert len(both) == 2 * len(obs) and both.n_tracks == 2 * obs.n_tracks
    assert np.array_equal(both.obs_track[len(obs) :], obs.obs_track + obs.n_tracks)
    assert len(both.sessions) == 2 and both.track_session.max() == 1
    assert np.abs(both.track_xy[obs.n_tracks :] - both.track_xy[: obs.n_tracks]).min() >= 1e5 - 1


def _hand_made(tracks: list[tuple[int, int]], obs_of: list[int], value: int) -> Observations:
    """Tracks of (session, ground-truth pole) and the track of each observation; images filled with value."""
    n, t = len(obs_of), len(tracks)
    return Observations(
        sessions=["s0", "s1"],
        obs_track=np.array(obs_of, np.int64),
        obs_session=np.array([tracks[k][0] for k in obs_of], np.int64),
        obs_scan=np.arange(n, dtype=np.int64),
        obs_range=np.full(n, 5.0, np.float32),
        obs_xy=np.zeros((n, 2)),
        obs_images=np.full((n, 2, 3), value, np.uint8),
        track_session=np.array([s for s, _ in tracks], np.int64),
        track_xy=np.zeros((t, 2)),
        track_count=np.bincount(obs_of, minlength=t).astype(np.int64),
        track_images=np.full((t, 2, 3), value, np.uint8),
        track_gt=np.array([g for _, g in tracks], np.int64),
        source=f"sensor{value}",
    )


def test_a_map_from_another_sensor_replaces_the_first_session_only() -> None:
    queries = _hand_made([(0, 7), (1, 7), (1, 8)], [0, 1, 1, 2], value=1)
    mapped = _hand_made([(0, 8), (0, 7), (1, 9)], [0, 1, 1, 2, 2], value=2)
    mixed = queries.with_map_from(mapped)
    # the map's two first-session tracks first, then the queries' two later ones
    assert mixed.track_session.tolist() == [0, 0, 1, 1]
    assert mixed.track_gt.tolist() == [8, 7, 7, 8]
    assert mixed.track_images[:, 0, 0].tolist() == [2, 2, 1, 1]
    assert mixed.obs_track.tolist() == [0, 1, 1, 2, 2, 3]
    assert mixed.obs_session.tolist() == [0, 0, 0, 1, 1, 1]
    assert mixed.obs_images[:, 0, 0].tolist() == [2, 2, 2, 1, 1, 1]
    assert mixed.sessions == ["sensor2:s0", "s1"]


def _placed(source: str, drives: list[str], tracks: list[tuple[int, float]], value: int) -> Observations:
    """Tracks of (drive index, x) with two observations each, all images filled with ``value``."""
    t = len(tracks)
    obs_of = [k for k in range(t) for _ in range(2)]
    n = len(obs_of)
    xy = np.array([[x, 0.0] for _, x in tracks])
    return Observations(
        sessions=drives,
        obs_track=np.array(obs_of, np.int64),
        obs_session=np.array([tracks[k][0] for k in obs_of], np.int64),
        obs_scan=np.arange(n, dtype=np.int64),
        obs_range=np.full(n, 5.0, np.float32),
        obs_xy=xy[obs_of],
        obs_images=np.full((n, 2, 3), value, np.uint8),
        track_session=np.array([d for d, _ in tracks], np.int64),
        track_xy=xy,
        track_count=np.full(t, 2, np.int64),
        track_images=np.full((t, 2, 3), value, np.uint8),
        track_gt=np.full(t, -1, np.int64),
        source=source,
    )


def test_one_world_seen_by_two_sensors_links_a_pole_across_sensors_only() -> None:
    # the dense sensor's drive s0 sees poles at x = 0 and 10, its drive s1 the pole at 0 again; the sparse
    # sensor's drive s0 sees the pole at 0 (0.3 m off) and one at 20 of its own
    dense = _placed("dense", ["s0", "s1"], [(0, 0.0), (0, 10.0), (1, 0.1)], value=1)
    sparse = _placed("sparse", ["s0", "s1"], [(0, 0.3), (0, 20.0)], value=2)
    world = Observations.concat([dense, sparse], same_world=True)
    assert world.sessions == ["dense:s0", "dense:s1", "sparse:s0", "sparse:s1"]
    assert world.track_xy[:, 0].tolist() == [0.0, 10.0, 0.1, 0.3, 20.0]
    # across sensors only: dense s0 and sparse s0 at x = 0 are one; dense s1's pass there stays its own
    labels = link_tracks(world, 1.5, across_sensors=True)
    assert labels[0] == labels[3] and len(set(labels.tolist())) == 4
    assert len(set(link_tracks(world, 1.5).tolist())) == 3  # every session: the three at x = 0 are one
    sampler = _Sampler(world, np.arange(world.n_tracks), TrainConfig(link_sensors=True, pass_view=0.5))
    linked = next(k for k, u in enumerate(sampler.units) if len(u[2]) == 2)
    rng = np.random.default_rng(0)
    for _ in range(20):  # each of the two views from another sensor, never two of one
        x, y = sampler.views([linked], rng)
        assert sorted(float(v) for v in x[:, 0].amax(dim=(1, 2))) == [1.0, 2.0]
        assert y.tolist() == [y[0].item()] * 2


def test_one_world_needs_a_data_set_per_sensor() -> None:
    dense = _placed("dense", ["s0"], [(0, 0.0)], value=1)
    with pytest.raises(DatasetError, match="its own data set"):
        Observations.concat([dense, dense], same_world=True)
