"""Tracking poles across a pass of the small simulated town."""

from pathlib import Path

import numpy as np

from poleimage.sim import Dataset
from poleimage.training.tracking import Observations, collect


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
