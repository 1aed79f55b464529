"""The service end to end over HTTP on a simulated city, scored against the simulator's ground truth.

1. The map drive (session 0) is uploaded with its poses as priors; every proposed new pole is accepted as map
   version 1 (the documented path from an empty map).
2. Session 1 is uploaded with noisy pose priors; thresholds are calibrated on its observations and passes
   (the first revisit: the map drive's own observations made the references and would match them too
   well) and held for the sessions after; then session 2 without any prior, scan by scan, and the sessions
   after it with priors again (more passes to confirm or withdraw what was proposed).
3. Scored: identification of detected poles (against the ground-truth pole each detection and each map pole
   is), the pose estimated without a prior, change proposals against the real static changes, and how often
   unchanged poles raise a change (nuisance: parked cars, pedestrians, foliage).
"""

from __future__ import annotations

import json
import logging
import math
import sqlite3
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from harness.server import ROLES, LocalServer
from poleimage.client import Client
from poleimage.errors import PoleImageError
from poleimage.evaluation.priors import prior_json
from poleimage.matching import MatchConfig, yaw_of
from poleimage.sim.dataset import Dataset

logger = logging.getLogger(__name__)
Progress = Callable[[str, int, int], None]
GT_MATCH_M = 0.5
SIZE_CLASSES = (("< 0.05", 0.05), ("0.05-0.2", 0.2), ("0.2-0.5", 0.5), ("> 0.5", float("inf")))
# a change's range band: the nearest any scan came to it from its session on
RANGE_BANDS = (("0-5", 5.0), ("5-10", 10.0), ("10-15", 15.0), ("15-20", 20.0), ("> 20", float("inf")))
PASS_KINDS = ("changed", "tilted")  # the proposals a pass raises, which later passes confirm or withdraw
REGION_MATCH_M = 2.0  # a proposed region's centre this near a real change's position is that change
# the issue's target: recall of the observable changes of TARGET_MIN_M3 or more, seen within TARGET_RANGE_M by
# TARGET_SCANS or more scans of one pass (a session from the change's on)
TARGET_MIN_M3, TARGET_RANGE_M, TARGET_SCANS = 0.1, 15.0, 2


@dataclass(frozen=True)
class Keys:
    robot: Client
    operator: Client
    admin: Client


# a scan the service posed this far off stands at another place, not imprecisely at its own: the matcher's
# own distance between places (MatchConfig.distinct_m), and a heading no pole match leaves that far off
WRONG_PLACE_M, WRONG_YAW_DEG = MatchConfig().distinct_m, 10.0


# the odometry a robot gives, where asked: each scan's true pose off by N(0, 2 cm) in x and y and N(0, 0.1
# degrees) in heading, independently (a wheel or lidar odometry's error over the few metres between scans)
ODOMETRY_SIGMA = (0.02, 0.1)


def odometry_of(pose: npt.NDArray[np.float64], rng: np.random.Generator) -> npt.NDArray[np.float64]:
    """A scan's odometry (4, 4) as a robot would give it: ``pose`` off by ``ODOMETRY_SIGMA``."""
    out = np.array(pose, np.float64)
    out[:2, 3] += rng.normal(0.0, ODOMETRY_SIGMA[0], 2)
    a = math.radians(rng.normal(0.0, ODOMETRY_SIGMA[1]))
    turn = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])
    out[:3, :3] = turn @ out[:3, :3]
    return out


def _upload_session(
    keys: Keys,
    ds: Dataset,
    s: int,
    prior: tuple[float, float] | None,
    every: int,
    rng: np.random.Generator,
    progress: Progress | None,
    sensor: str | None = None,
    odometry: np.random.Generator | None = None,
) -> list[tuple[int, dict[str, Any]]]:
    sess = ds.sessions[s]
    out = []
    idx = list(range(0, len(sess), every))
    for n, i in enumerate(idx):
        meta: dict[str, Any] = {"robot": "eval-robot", "session": sess.name, "frame": i}
        if sensor is not None:
            meta["sensor"] = sensor
        if prior is not None:
            meta["pose_prior"] = prior_json(sess.poses[i], prior[0], prior[1], rng)
        if odometry is not None:
            meta["odometry"] = odometry_of(sess.poses[i], odometry).tolist()
        res = keys.robot.upload_file(sess.scan_path(i), meta, idempotency_key=f"{sess.name}-{i:06d}")
        out.append((i, res))
        if progress:
            progress(f"session {s}", n + 1, len(idx))
    return out


def run(
    keys: Keys,
    ds: Dataset,
    every: int = 1,
    prior_sigma: tuple[float, float] = (1.0, 2.0),
    seed: int = 0,
    progress: Progress | None = None,
    without_prior: int | None = 2,
    sensor: str | None = None,
    calibrate: bool = True,
    map_ds: Dataset | None = None,
    odometry: bool = False,
) -> dict[str, Any]:
    """Run the protocol against an empty service; returns the scores (JSON-ready). ``without_prior``: the
    session uploaded without pose priors (None: every session with them); ``sensor``: the sensor the
    uploads name in their metadata (None: they name none, and the service tells it from each scan);
    ``calibrate``: calibrate the thresholds after the first revisit (False: a town too small to, judged by
    the threshold before a calibration); ``map_ds``: the map drive from this data set's first session
    instead (the same town of the same seed seen by another sensor: a map made with one sensor, queried
    with another); ``odometry``: every upload gives its odometry (``odometry_of``: a sparse sensor's poles
    are then found in windows of scans)."""
    if not ds.simulated or len(ds.sessions) < 3:
        raise ValueError("the service benchmark needs a simulated data set with three sessions")
    rng = np.random.default_rng(seed)
    gt_all: dict[int, tuple[float, float]] = {}
    for sess in ds.sessions:
        for p in sess.poles:
            gt_all[p.id] = (p.x, p.y)
    mapping = ds if map_ds is None else map_ds
    same_poles = [p.id for p in mapping.sessions[0].poles] == [p.id for p in ds.sessions[0].poles]
    if not same_poles:
        raise PoleImageError(
            "the map's data set is not of the same town: its poles differ (simulate it with the same seed "
            "and size)"
        )
    odo = np.random.default_rng(seed + 1) if odometry else None  # its own stream: the priors' as without
    named = None if map_ds else sensor
    mapped = _upload_session(keys, mapping, 0, (0.0, 0.0), every, rng, progress, named, odo)
    first = keys.operator.accept_all("new", note="first map: the poles of the map drive")
    map_poles = keys.robot.get("/v1/map")["poles"]
    runs = {1: _upload_session(keys, ds, 1, prior_sigma, every, rng, progress, sensor, odo)}
    # thresholds from the first revisit: observations independent of the references they are judged by
    cal = keys.admin.calibrate() if calibrate else None
    for s in range(2, len(ds.sessions)):
        prior = None if s == without_prior else prior_sigma
        runs[s] = _upload_session(keys, ds, s, prior, every, rng, progress, sensor, odo)
    # ground truth of each map pole: the nearest pole of the map drive's world
    s0 = mapping.sessions[0]
    tree0 = cKDTree(np.array([(p.x, p.y) for p in s0.poles]))
    ids0 = [p.id for p in s0.poles]
    map_gt: dict[int, int] = {}
    for mp in map_poles:
        d, j = tree0.query([mp["x"], mp["y"]])
        if d <= GT_MATCH_M:
            map_gt[mp["pole_id"]] = ids0[j]
    mapped_gt = set(map_gt.values())
    scores: dict[str, Any] = {
        "map_version": first["map_version"],
        "map_poles": len(map_poles),
        "map_poles_true": len(map_gt),
        "map_drive_true_poles": len(s0.poles),
        "calibration": None
        if cal is None
        else {"threshold": cal["thresholds"]["overall"], "observations": cal["observations"]},
        # the scans whose poles were found in a window of scans (the odometry given, a sparse sensor)
        "windowed_scans": sum(
            1 for _, r in [*mapped, *(x for v in runs.values() for x in v)] if r.get("window_scans", 1) > 1
        ),
        "scans": len(mapped) + sum(len(v) for v in runs.values()),
    }
    unchanged_obs = exceed_obs = 0
    unchanged_passes: set[tuple[int, int]] = set()  # (session, map pole) of unchanged poles seen
    changed_near = _changed_poles(ds)
    for s, results in runs.items():
        sess = ds.sessions[s]
        tree = cKDTree(np.array([(p.x, p.y) for p in sess.poles]))
        ids = [p.id for p in sess.poles]
        answerable = correct = identified = wrong = 0
        errs: list[tuple[float, float]] = []
        own: list[bool] = []  # posed by the service itself, not the prior passed on
        off: list[dict[str, Any]] = []  # the scans it posed at another place (WRONG_PLACE_M, WRONG_YAW_DEG)
        sources: dict[str, int] = {}
        wrong_by: dict[str, int] = {}
        wrong_what: dict[str, int] = {}
        for i, res in results:
            sources[res["pose"]["source"]] = sources.get(res["pose"]["source"], 0) + 1
            pose = sess.poses[i]
            if res["pose"]["matrix"] is not None:
                est = np.array(res["pose"]["matrix"]).reshape(4, 4)
                dyaw = math.degrees(abs((yaw_of(est) - yaw_of(pose) + math.pi) % (2 * math.pi) - math.pi))
                errs.append((float(np.hypot(*(est[:2, 3] - pose[:2, 3]))), dyaw))
                own.append(res["pose"]["source"] != "prior")
                if own[-1] and (errs[-1][0] > WRONG_PLACE_M or dyaw > WRONG_YAW_DEG):
                    off.append(
                        {
                            "frame": i,
                            "source": res["pose"]["source"],
                            "error_m": round(errs[-1][0], 3),
                            "yaw_error_deg": round(dyaw, 3),
                            "matched_poles": res["pose"]["matched_poles"],
                        }
                    )
            for det in res["detections"]:
                w = pose[:3, :3] @ np.array([det["x"], det["y"], det["z"]]) + pose[:3, 3]
                d, j = tree.query(w[:2])
                truth = ids[j] if d <= GT_MATCH_M else None
                said = map_gt.get(det["pole_id"]) if det["status"] == "identified" else None
                if det["status"] == "identified":
                    identified += 1
                    wrong += int(said != truth)
                    src = res["pose"]["source"]
                    wrong_by[src] = wrong_by.get(src, 0) + int(said != truth)
                    if said != truth:
                        # what was taken for a mapped pole: no pole at all, a pole the map lacks, or a
                        # false map pole (one no real pole stands at)
                        what = (
                            "no pole"
                            if truth is None
                            else "unmapped pole"
                            if truth not in mapped_gt
                            else ("false map pole" if said is None else "another mapped pole")
                        )
                        wrong_what[what] = wrong_what.get(what, 0) + 1
                if truth is not None and truth in mapped_gt:
                    answerable += 1
                    correct += int(said == truth)
                judged = det["status"] == "identified" and det["threshold"] is not None
                if judged and said is not None and said not in changed_near:
                    unchanged_obs += 1
                    exceed_obs += int(det["drift"] > det["threshold"])
                if det["status"] == "identified" and said is not None and said not in changed_near and s >= 2:
                    unchanged_passes.add((s, det["pole_id"]))
        e = np.array(errs).reshape(-1, 2)
        scores[f"session_{s}"] = {
            "prior": s != without_prior,
            "scans": len(results),
            "detections": sum(len(r["detections"]) for _, r in results),
            "answerable": answerable,
            "correct": correct,
            "identification_rate": correct / answerable if answerable else None,
            "identified": identified,
            "identified_wrong": wrong,
            "identification_precision": 1 - wrong / identified if identified else None,
            "identified_wrong_by_pose_source": wrong_by,
            "identified_wrong_as": wrong_what,
            "scans_posed": len(e),
            "pose_sources": sources,
            "pose_error_median_m": float(np.median(e[:, 0])) if len(e) else None,
            "yaw_error_median_deg": float(np.median(e[:, 1])) if len(e) else None,
            "pose_error_max_m": float(e[:, 0].max()) if len(e) else None,
            "scans_posed_wrong": len(off),
            "posed_wrong": off,
        }
    scores["changes"] = _score_changes(keys, ds, map_gt, gt_all, mapped_gt, cal is not None)
    late = scores["changes"]["false_changed_raised_after_calibration"]
    scores["nuisance"] = {
        "descriptor_drift": {
            "unchanged_observations": unchanged_obs,
            "beyond_threshold": exceed_obs,
            "rate": exceed_obs / unchanged_obs if unchanged_obs else None,
        },
        "target_rate": None if cal is None else cal["false_alarm_rate"],
        "unchanged_passes_after_calibration": len(unchanged_passes),
        "proposals_on_unchanged_poles_after_calibration": late,  # raised, withdrawn since or not
        "proposal_rate": late / len(unchanged_passes) if unchanged_passes else None,
    }
    return scores


def _changed_poles(ds: Dataset) -> set[int]:
    """Every ground-truth pole whose 3 m surroundings (or itself) changed in a later session."""
    out: set[int] = set()
    for ch in ds.changes:
        out.add(ch.pole_id)
        out.update(ch.poles_within_3m)
    return out


def _score_changes(
    keys: Keys,
    ds: Dataset,
    map_gt: dict[int, int],
    gt_all: dict[int, tuple[float, float]],
    mapped_gt: set[int],
    calibrated: bool = True,
) -> dict[str, Any]:
    proposals = keys.robot.changes(status="pending")
    withdrawn = keys.robot.changes(status="withdrawn")
    poles = {c["pole_id"]: keys.robot.get(f"/v1/poles/{c['pole_id']}") for c in proposals + withdrawn}
    gt_tree = cKDTree(np.array(list(gt_all.values())))
    gt_ids = list(gt_all)
    real = [c for c in ds.changes if c.session >= 1]
    # without a calibration, every proposal counts as one after it
    calibrated_at = keys.admin.get("/v1/calibrations/latest")["created_at"] if calibrated else ""

    def scan_distances(k: int, places: list[Any]) -> npt.NDArray[np.float64]:
        """Each scan of session k: its horizontal distance to the nearest of ``places`` (x, y, ...)."""
        poses = ds.sessions[k].poses
        out: npt.NDArray[np.float64] = np.min(
            [np.hypot(poses[:, 0, 3] - q[0], poses[:, 1, 3] - q[1]) for q in places], axis=0
        )
        return out

    def driven_by(c: Any) -> bool:  # a later session came within 20 m of where it changed
        return any(
            bool((scan_distances(k, [c.position]) < 20.0).any()) for k in range(c.session, len(ds.sessions))
        )

    def seen_by_a_pass(c: Any) -> bool:  # TARGET_SCANS scans of one session within TARGET_RANGE_M of it
        places = [q for q in (c.position, c.from_position) if q is not None]
        return any(
            int((scan_distances(k, places) <= TARGET_RANGE_M).sum()) >= TARGET_SCANS
            for k in range(c.session, len(ds.sessions))
        )

    # a change is observable when a pole it touches is in the map, or when it is a new pole driven by
    observable = [
        c
        for c in real
        if ({c.pole_id, *c.poles_within_3m} & mapped_gt) or (c.kind == "pole_added" and driven_by(c))
    ]

    session_index = {sess.name: k for k, sess in enumerate(ds.sessions)}

    def matches_of(p: dict[str, Any]) -> tuple[int | None, list[int]]:
        gt = map_gt.get(p["pole_id"])
        ev = p.get("evidence")
        if p["kind"] == "changed" and ev is not None:
            # a region proposed by a pass: a real change there (or where a moved object came from), made
            # no later than that pass's session
            k = session_index.get(ev["proposed_by"].split("/", 1)[-1], len(ds.sessions))
            cx, cy = ev["regions"][0]["centre"][:2]
            return gt, [
                c.id
                for c in observable
                if c.session <= k
                and any(
                    q is not None and math.hypot(q[0] - cx, q[1] - cy) <= REGION_MATCH_M
                    for q in (c.position, c.from_position)
                )
            ]
        if p["kind"] == "tilted":  # a tilt proposed at a pole that was tilted by then
            k = session_index.get(str(ev["proposed_by"]).split("/", 1)[-1], len(ds.sessions)) if ev else 0
            return gt, [
                c.id for c in observable if c.kind == "pole_tilted" and c.pole_id == gt and c.session <= k
            ]
        if p["kind"] == "new":
            pole = poles[p["pole_id"]]
            d, j = gt_tree.query([pole["x"], pole["y"]])
            gt = gt_ids[j] if d <= 1.0 else None
        return gt, [c.id for c in observable if gt is not None and gt in {c.pole_id, *c.poles_within_3m}]

    objects: dict[int, list[dict[str, Any]]] = {}

    def nearest_object(k: int, x: float, y: float) -> dict[str, Any] | None:
        """The object of session k (objects.json: furniture, parked cars, people) nearest to (x, y)."""
        if k not in objects:
            path = ds.sessions[k].root / "objects.json" if k < len(ds.sessions) else None
            objects[k] = json.loads(path.read_text())["objects"] if path and path.exists() else []
        if not objects[k]:
            return None
        d, o = min(((math.hypot(o["x"] - x, o["y"] - y), o) for o in objects[k]), key=lambda t: t[0])
        return {"kind": o["kind"], "nuisance": bool(o["nuisance"]), "distance_m": d}

    def false_one(p: dict[str, Any]) -> dict[str, Any]:
        """A false proposal as an operator would want it explained: where, its region and score, and the
        object of the proposing session nearest to it (a parked car, a person, a bicycle...)."""
        ev = p.get("evidence") or {}
        regions = ev.get("regions") or []
        pole = poles[p["pole_id"]]
        x, y = regions[0]["centre"][:2] if regions else (pole["x"], pole["y"])
        k = session_index.get(str(ev.get("proposed_by", "")).split("/", 1)[-1], len(ds.sessions))
        out: dict[str, Any] = {"id": p["id"], "kind": p["kind"], "x": float(x), "y": float(y)}
        if p["kind"] == "tilted":
            out["tilt"] = {"change_deg": ev["change_deg"], "scans": ev["scans"]}
            out["session"] = k
        elif regions:
            r = regions[0]
            out["region"] = {"kind": r["kind"], "volume_m3": r["volume_m3"], "score": r["score"]}
            out["session"] = k
            out["nearest_object"] = nearest_object(k, float(x), float(y))
        else:  # a new pole: the nearest object of any session after the map drive, and its session
            near = [
                (s, o) for s in range(1, len(ds.sessions)) if (o := nearest_object(s, float(x), float(y)))
            ]
            if near:
                s_best, o_best = min(near, key=lambda t: t[1]["distance_m"])
                out["nearest_object"] = {**o_best, "session": s_best}
        return out

    hit: set[int] = set()
    false_list: list[dict[str, Any]] = []
    proposed_after: list[int] = []  # per true changed proposal: passes from its change to it, and to its
    confirmed_after: list[int] = []  # confirmation (the change's own session being pass 1)
    changes_by_id = {c.id: c for c in observable}
    true_props = false_changed = false_tilted = false_late = completion = correction = false_new = 0
    false_new_by = {"no_pole": 0, "mapped_pole": 0}
    confirmed = {"true": 0, "false": 0}
    by_kind: dict[str, dict[str, int]] = {}
    for p in proposals:
        gt, matches = matches_of(p)
        k = by_kind.setdefault(p["kind"], {"proposed": 0, "true": 0})
        k["proposed"] += 1
        if p["kind"] in PASS_KINDS and p["support"] >= 2:
            confirmed["true" if matches else "false"] += 1
        if matches:
            hit.update(matches)
            true_props += 1
            k["true"] += 1
            if p["kind"] in PASS_KINDS and p.get("passes"):
                start = min(changes_by_id[m].session for m in matches)
                support = [session_index.get(key.split("/", 1)[-1], 0) for key, v in p["passes"].items()]
                supporting = sorted(
                    i for i, (_, v) in zip(support, p["passes"].items(), strict=True) if v == "supports"
                )
                if supporting:
                    proposed_after.append(supporting[0] - start + 1)
                if len(supporting) >= 2:
                    confirmed_after.append(supporting[1] - start + 1)
        elif p["kind"] == "new" and gt is not None and gt not in mapped_gt:
            completion += 1  # a pole the map drive missed: new to the map, not a change of the world
        elif p["kind"] == "removed" and gt is None:
            correction += 1  # a map pole that was never a real one: removing it corrects the map
        elif p["kind"] == "new":
            false_new += 1
            false_list.append(false_one(p))
            # no pole of the world within 1 m (a false detection seen often enough), or a second candidate
            # of a pole the map holds
            false_new_by["no_pole" if gt is None else "mapped_pole"] += 1
        elif p["kind"] in PASS_KINDS:
            false_changed += 1
            false_tilted += int(p["kind"] == "tilted")
            false_list.append(false_one(p))
            false_late += int(p["created_at"] > calibrated_at)
    withdrawn_true = sum(1 for p in withdrawn if matches_of(p)[1])
    withdrawn_late = sum(1 for p in withdrawn if not matches_of(p)[1] and p["created_at"] > calibrated_at)
    judged = len(proposals) - completion - correction
    target = [c for c in observable if c.volume_m3 >= TARGET_MIN_M3 and seen_by_a_pass(c)]
    found_by: dict[str, list[int]] = {}
    by_size: dict[str, list[int]] = {name: [0, 0] for name, _ in SIZE_CLASSES}
    by_range: dict[str, list[int]] = {name: [0, 0] for name, _ in RANGE_BANDS}

    def nearest_m(c: Any) -> float:  # the nearest any scan came to the change from its session on
        places = [q for q in (c.position, c.from_position) if q is not None]
        return min(float(scan_distances(k, places).min()) for k in range(c.session, len(ds.sessions)))

    for c in observable:
        size = next(name for name, top in SIZE_CLASSES if c.volume_m3 < top)
        band = next(name for name, top in RANGE_BANDS if nearest_m(c) < top)
        for tally in (found_by.setdefault(c.kind, [0, 0]), by_size[size], by_range[band]):
            tally[0] += 1
            tally[1] += int(c.id in hit)
    return {
        "real_changes": len(real),
        "observable": len(observable),
        "found": len(hit),
        "recall": len(hit) / len(observable) if observable else None,
        # the issue's target set: observable, TARGET_MIN_M3 or more, seen by a pass within TARGET_RANGE_M
        "target_observable": len(target),
        "target_found": sum(c.id in hit for c in target),
        "target_recall": sum(c.id in hit for c in target) / len(target) if target else None,
        "proposals": len(proposals),
        "map_completion": completion,
        "map_correction": correction,
        "true_proposals": true_props,
        "precision": true_props / judged if judged else None,
        "false_changed": false_changed,  # changed and tilted
        "false_tilted": false_tilted,
        "false_changed_after_calibration": false_late,
        "false_changed_raised_after_calibration": false_late + withdrawn_late,  # pending or withdrawn
        "changed_confirmed": confirmed,
        "withdrawn": {"true": withdrawn_true, "false": len(withdrawn) - withdrawn_true},
        "false_new": false_new,
        "false_new_by": false_new_by,
        "by_kind": by_kind,
        "recall_by_change_kind": {k: {"observable": n, "found": f} for k, (n, f) in sorted(found_by.items())},
        "recall_by_size_m3": {k: {"observable": n, "found": f} for k, (n, f) in by_size.items()},
        "recall_by_range_m": {k: {"observable": n, "found": f} for k, (n, f) in by_range.items()},
        "passes_to_propose_median": float(np.median(proposed_after)) if proposed_after else None,
        "passes_to_confirm_median": float(np.median(confirmed_after)) if confirmed_after else None,
        "missed": [
            {"id": c.id, "kind": c.kind, "session": c.session, "pole": c.pole_id, "volume_m3": c.volume_m3}
            for c in observable
            if c.id not in hit
        ],
        "false_proposals": false_list,  # pending, neither true nor completing or correcting the map
    }


def run_against(
    data: str | Path,
    server: str | None,
    keys: tuple[str, str, str],
    every: int = 1,
    progress: Progress | None = None,
    sensor: str | None = None,
    map_data: str | Path | None = None,
    odometry: bool = False,
) -> dict[str, Any]:
    """``run`` on the data set at ``data`` against ``server`` with (robot, operator, admin) keys; with no
    server, a fresh local one (``poleimage serve``, its own SQLite file) is started and stopped."""
    from poleimage.sim.dataset import load_dataset

    ds = load_dataset(data)
    map_ds = None if map_data is None else load_dataset(map_data)
    if server is not None:
        if not all(keys):
            raise PoleImageError("with a server, give a robot, an operator and an admin key")
        clients = Keys(*(Client(server, k, timeout_s=120.0) for k in keys))
        return run(clients, ds, every, progress=progress, sensor=sensor, map_ds=map_ds, odometry=odometry)
    with (
        tempfile.TemporaryDirectory(prefix="poleimage-eval-") as tmp,
        LocalServer(Path(tmp)) as srv,
    ):
        clients = Keys(*(Client(srv.url, srv.keys[role], timeout_s=120.0) for role in ROLES))
        scores = run(clients, ds, every, progress=progress, sensor=sensor, map_ds=map_ds, odometry=odometry)
        scores["store"] = store_size(Path(tmp) / "poleimage.db")
        return scores


def store_size(db_file: Path) -> dict[str, Any]:
    """What the map keeps per pole, read off a service's SQLite file after a run (read-only): the mean bytes
    of a pole state's reference (the summed votes: the static reference with visibility; the reference
    descriptor; the reference Pole-Image), of an observation's stored parts, and the pages of each table
    and its indexes (SQLite's ``dbstat``) per mapped pole (the rows of candidates and removed poles
    included)."""
    con = sqlite3.connect(f"file:{db_file}?mode=ro", uri=True)
    try:
        poles = con.execute("SELECT COUNT(*) FROM poles WHERE status = 'mapped'").fetchone()[0]
        states, votes, desc, image = con.execute(
            "SELECT COUNT(*), AVG(LENGTH(votes)), AVG(LENGTH(descriptor)), AVG(LENGTH(image))"
            " FROM pole_states"
        ).fetchone()
        obs_row = con.execute(
            "SELECT COUNT(*), AVG(LENGTH(votes)), AVG(LENGTH(local_points)), AVG(LENGTH(local_labels)),"
            " AVG(LENGTH(descriptor)), AVG(LENGTH(image)) FROM observations"
        ).fetchone()
        pages = dict(con.execute("SELECT name, SUM(pgsize) FROM dbstat GROUP BY name").fetchall())
    finally:
        con.close()
    per_pole = {
        table: sum(b for name, b in pages.items() if name == table or name.startswith(f"ix_{table}_"))
        / max(poles, 1)
        for table in ("poles", "pole_states", "observations")
    }
    return {
        "poles": poles,
        "pole_states": states,
        "state_bytes_mean": {"votes": votes, "descriptor": desc, "image": image},
        "observations": obs_row[0],
        "observation_bytes_mean": dict(
            zip(("votes", "local_points", "local_labels", "descriptor", "image"), obs_row[1:], strict=True)
        ),
        "table_bytes_per_pole": per_pole,
        "file_bytes": db_file.stat().st_size,
    }


def _share(found: int, n: int) -> str:
    return f"{found} of {n} ({found / n:.3f})" if n else "none"


def _figure(x: float | None, fmt: str = ".3f") -> str:
    """A score, or "none" where there was nothing to score (no identification, no posed scan)."""
    return "none" if x is None else format(x, fmt)


def summary(scores: dict[str, Any]) -> dict[str, list[tuple[str, str]]]:
    """The scores of ``run`` as tables to read: title -> rows of (what, figure)."""
    ch, nu = scores["changes"], scores["nuisance"]
    judged = ch["proposals"] - ch["map_completion"] - ch["map_correction"]
    head = [
        ("recall, observable changes", _share(ch["found"], ch["observable"])),
        (
            "recall, the target set (>= 0.1 m^3, seen by a pass)",
            _share(ch["target_found"], ch["target_observable"]),
        ),
        ("precision, pending proposals", _share(ch["true_proposals"], judged)),
        (
            "nuisance: unchanged passes proposing after calibration",
            _share(
                nu["proposals_on_unchanged_poles_after_calibration"], nu["unchanged_passes_after_calibration"]
            ),
        ),
        (
            "passes to propose / confirm (median)",
            f"{ch['passes_to_propose_median']} / {ch['passes_to_confirm_median']}",
        ),
        (
            "false new poles / false changed (of them tilted)",
            f"{ch['false_new']} / {ch['false_changed']} ({ch['false_tilted']})",
        ),
        ("map completions / corrections (not judged)", f"{ch['map_completion']} / {ch['map_correction']}"),
    ]
    tables = {"change proposals": head}
    for title, key in (
        ("recall by change kind", "recall_by_change_kind"),
        ("recall by size (m^3)", "recall_by_size_m3"),
        ("recall by range band (nearest scan, m)", "recall_by_range_m"),
    ):
        tables[title] = [(k, _share(v["found"], v["observable"])) for k, v in ch[key].items()]
    tables["identification"] = [
        (
            f"{name}, {'with' if v['prior'] else 'without'} a prior",
            f"{_figure(v['identification_rate'])} identified, "
            f"{_figure(v['identification_precision'])} right, "
            f"{v['scans_posed']} of {v['scans']} scans posed (median error "
            f"{_figure(v['pose_error_median_m'], '.2f')} m, {_figure(v['yaw_error_median_deg'], '.2f')} deg)",
        )
        for name, v in scores.items()
        if name.startswith("session_")
    ]
    if scores.get("windowed_scans"):
        tables["identification"].append(
            (
                "scans whose poles were found in windows of scans",
                f"{scores['windowed_scans']} of {scores['scans']}",
            )
        )
    if "store" in scores:
        st = scores["store"]
        ref = st["state_bytes_mean"]
        per = st["table_bytes_per_pole"]
        tables["the store (SQLite), per mapped pole"] = [
            (
                "mapped poles / pole states / observations",
                f"{st['poles']} / {st['pole_states']} / {st['observations']}",
            ),
            (
                "a state's reference: votes / descriptor / Pole-Image (mean bytes)",
                f"{ref['votes'] or 0:.0f} / {ref['descriptor'] or 0:.0f} / {ref['image'] or 0:.0f}",
            ),
            (
                "table pages per mapped pole: poles / pole_states / observations (bytes)",
                f"{per['poles']:.0f} / {per['pole_states']:.0f} / {per['observations']:.0f}",
            ),
            ("the file per mapped pole (bytes)", f"{st['file_bytes'] / max(st['poles'], 1):.0f}"),
        ]
    return tables
