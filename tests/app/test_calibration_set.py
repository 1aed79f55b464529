"""Which passes the change-evidence calibration reads: every pass of a mapped pole, but a pole whose pending
change two passes confirmed (a proposal one pass raised stays in: most are false, and leaving every such pole
out calibrates on the quiet poles only)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.admin.service import calibration_pass_scores, latest_evidence_thresholds
from app.core.db import Base, make_engine
from app.core.models import ApiKey, Calibration, Change, EncoderVersion, Observation, Pole, Scan
from poleimage.change.drift import Thresholds
from poleimage.change.scorer import RegionScorer

ENC = "enc-test"
SCORER = "region-logreg-test"


def _pole(db: Session, x: float) -> Pole:
    p = Pole(status="mapped", x=x, y=0.0, z=0.0, radius=0.1)
    db.add(p)
    db.flush()
    return p


def _pass(
    db: Session, pole: Pole, session: str, score: float, range_m: float, scorer: str = "region-logreg-test"
) -> None:
    scan = Scan(
        robot="r1",
        session=session,
        api_key_id=1,
        request_sha256="0" * 64,
        file_name="x.bin",
        file_format="bin",
        points=1,
        pose_source="prior",
        detections=1,
        identified=1,
        encoder_version=ENC,
        response={},
    )
    db.add(scan)
    db.flush()
    db.add(
        Observation(
            scan_id=scan.id,
            pole_id=pole.id,
            detection=0,
            sx=0.0,
            sy=0.0,
            sz=0.0,
            range_m=range_m,
            radius=0.1,
            height=3.0,
            score=1.0,
            descriptor=b"",
            encoder_version=ENC,
            image=b"",
            image_frame="world",
            local_points=b"",
            pass_score=score,
            pass_scorer=scorer,
        )
    )
    db.flush()


def _change(db: Session, pole: Pole, status: str, support: int, kind: str = "changed") -> None:
    db.add(Change(pole_id=pole.id, kind=kind, status=status, observation_ids=[], support=support))
    db.flush()


def test_calibration_keeps_proposed_poles_and_sets_aside_confirmed_ones(tmp_path: Path) -> None:
    engine = make_engine(f"sqlite:///{tmp_path / 'c.db'}")
    Base.metadata.create_all(engine)
    with Session(engine) as db:
        db.add(ApiKey(name="k", role="robot", prefix="p", key_hash="h"))
        db.add(EncoderVersion(id=ENC, meta={}))
        quiet, proposed, confirmed, rejected, candidate = (_pole(db, float(k)) for k in range(5))
        candidate.status = "candidate"
        _change(db, proposed, "pending", support=1)  # one pass: stays in
        _change(db, confirmed, "pending", support=2)  # two passes: set aside
        _change(db, rejected, "rejected", support=2)  # decided false: stays in
        _change(db, quiet, "pending", support=3, kind="new")  # the pole's own mapping: no bearing
        for pole, score in (
            (quiet, 0.01),
            (proposed, 0.4),
            (confirmed, 0.9),
            (rejected, 0.3),
            (candidate, 0.7),
        ):
            _pass(db, pole, "s1", score / 2, 12.0)
            _pass(db, pole, "s1", score, 8.0)  # the pass's last observation carries its score
        scores, nearest = calibration_pass_scores(db, SCORER)
        assert sorted(scores.tolist()) == [0.01, 0.3, 0.4]
        assert np.all(nearest == 8.0)
        # another scorer's scores are not this scorer's to calibrate on
        _pass(db, quiet, "s2", 0.1, 6.0, scorer="volume")
        _pass(db, quiet, "s2", 0.2, 5.0, scorer="volume")
        assert sorted(calibration_pass_scores(db, SCORER)[0].tolist()) == [0.01, 0.3, 0.4]
        assert calibration_pass_scores(db, "volume")[0].tolist() == [0.2]
        # a pass is judged after each scan: its highest score from its second scan on is what counts
        # (0.6, where it would have proposed, not its last 0.05); its first scan alone never does (0.9)
        _pass(db, proposed, "s3", 0.9, 9.0)
        _pass(db, proposed, "s3", 0.6, 7.0)
        _pass(db, proposed, "s3", 0.05, 4.0)
        _pass(db, rejected, "s4", 0.9, 9.0)  # a pass of one scan: left out
        scores, nearest = calibration_pass_scores(db, SCORER)
        assert sorted(zip(scores.tolist(), nearest.tolist(), strict=True)) == [
            (0.01, 8.0),
            (0.3, 8.0),
            (0.4, 8.0),
            (0.6, 4.0),
        ]
        # a decision (a rejection, a withdrawal) marks the passes it rested on judged, never to propose again,
        # but they stay the calibration's: the false alarms its thresholds must hold
        last = int(db.scalar(select(func.max(Observation.id))) or 0)
        rejected.judged_until = last
        db.flush()
        assert sorted(calibration_pass_scores(db, SCORER)[0].tolist()) == [0.01, 0.3, 0.4, 0.6]
        # what made a pole's reference is left out: it would match the reference too well
        quiet.reference_until = last
        db.flush()
        assert sorted(calibration_pass_scores(db, SCORER)[0].tolist()) == [0.3, 0.4, 0.6]


def test_evidence_thresholds_set_on_another_scorers_scores_are_not_used(tmp_path: Path) -> None:
    engine = make_engine(f"sqlite:///{tmp_path / 'c.db'}")
    Base.metadata.create_all(engine)
    evidence = Thresholds(0.3, 0.01, 100, (0.0, 5.0, 10.0, 20.0), (None, None, None)).to_json()
    with Session(engine) as db:
        db.add(EncoderVersion(id=ENC, meta={}))
        db.flush()
        for tag in ({}, {"scorer": "region-logreg-0000000000"}, {"scorer": RegionScorer.default().version}):
            db.add(
                Calibration(
                    encoder_version=ENC,
                    created_by="admin",
                    false_alarm_rate=0.01,
                    observations=100,
                    thresholds={"evidence": {**evidence, **tag}},
                )
            )
            db.flush()
            used = latest_evidence_thresholds(db, ENC)
            # untagged (the volume's m^3, before the scorer) and another scorer's: the default holds
            assert (used is not None) == (tag.get("scorer") == RegionScorer.default().version)
        assert used is not None and used.overall == 0.3
