"""The change kinds beyond furniture and poles (``--change-kinds all``), checked in the worlds the
simulator builds for each session (no scans are drawn)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from poleimage.sim import SimConfig
from poleimage.sim import objects as ob
from poleimage.sim.city import build_city
from poleimage.sim.config import ALL_CHANGE_KINDS, MORE_CHANGE_KINDS, ChangesConfig
from poleimage.sim.sessions import Change, SessionWorld, build_sessions


@pytest.fixture(scope="module")
def worlds() -> tuple[list[SessionWorld], list[Change]]:
    base = SimConfig.preset("small", seed=3)
    cfg = base.model_copy(update={"changes": ChangesConfig(per_session=10, kinds=ALL_CHANGE_KINDS)})
    city = build_city(cfg.city, np.random.default_rng([cfg.seed, 1]))
    return build_sessions(city, cfg)


def _obj(world: SessionWorld, uid: int) -> ob.SimObject | None:
    return next((o for o in world.static if o.uid == uid), None)


def test_every_kind_is_placed(worlds: tuple[list[SessionWorld], list[Change]]) -> None:
    _, changes = worlds
    assert {c.kind for c in changes} == set(ALL_CHANGE_KINDS)


def test_each_new_kind_changes_the_world_as_it_says(worlds: tuple[list[SessionWorld], list[Change]]) -> None:
    sessions, changes = worlds
    seen = set()
    for c in changes:
        if c.kind not in MORE_CHANGE_KINDS:
            continue
        seen.add(c.kind)
        before, after = _obj(sessions[c.session - 1], c.object_id), _obj(sessions[c.session], c.object_id)
        for later in sessions[c.session :]:  # a change persists
            assert (_obj(later, c.object_id) is None) == (c.kind == "tree_felled"), c
        assert c.volume_m3 > 0 and c.from_position is None, c
        if c.kind == "sign_removed":
            assert before is not None and after is not None and after.pole is not None
            labels = ob.semantic(before.mesh.labels)
            assert (labels == ob.TRAFFIC_SIGN).any() and not (
                ob.semantic(after.mesh.labels) == ob.TRAFFIC_SIGN
            ).any()
            assert c.volume_m3 == pytest.approx(before.volume() - after.volume(), abs=1e-4)
            assert c.touches(c.pole_id)
        elif c.kind == "sign_replaced":
            assert before is not None and after is not None

            def plates(o: ob.SimObject) -> np.ndarray:
                m = o.mesh
                out: np.ndarray = m.vertices[np.unique(m.triangles[ob.semantic(m.labels) == ob.TRAFFIC_SIGN])]
                return out

            old, new = plates(before), plates(after)
            assert len(new) == 8  # one plate, a box
            assert new[:, 2].max() == pytest.approx(old[:, 2].max(), abs=1e-6)  # hung as high as before
            spans = [
                (np.ptp(v[:, 2]), np.ptp(v[:, :2], axis=0).max())
                for v in (old[old[:, 2] > old[:, 2].max() - 0.9], new)
            ]
            assert abs(spans[0][0] - spans[1][0]) + abs(spans[0][1] - spans[1][1]) > 0.05  # another shape
            # the post is the same
            post = ob.semantic(before.mesh.labels) != ob.TRAFFIC_SIGN
            assert (
                ob.semantic(after.mesh.labels)[: int(post.sum())].tolist()
                == ob.semantic(before.mesh.labels)[post].tolist()
            )
            assert c.touches(c.pole_id)
        elif c.kind == "pole_tilted":
            assert before is not None and after is not None
            top_before = before.mesh.vertices[np.argmax(before.mesh.vertices[:, 2])]
            height = top_before[2] - before.z
            top = after.mesh.vertices[np.argmax(after.mesh.vertices[:, 2])]
            lean = math.degrees(math.atan2(math.hypot(*(top[:2] - top_before[:2])), height))
            assert 4.0 <= lean <= 11.0, (c, lean)  # its highest point, not exactly the shaft's axis
            # its base stays where it stood: the lowest vertices hardly move
            low = before.mesh.vertices[:, 2] < before.z + 0.05
            assert np.abs(after.mesh.vertices[low] - before.mesh.vertices[low]).max() < 0.05
            assert c.touches(c.pole_id)
        elif c.kind == "tree_felled":
            assert before is not None and before.kind == "tree" and c.touches(c.pole_id)
        else:  # a bus shelter or a boundary segment, new beside its pole
            assert before is None and after is not None
            assert after.kind == ("bus_shelter" if c.kind == "shelter_added" else after.kind)
            assert c.kind == "shelter_added" or after.kind in ("fence", "wall", "hedge")
            pole = _obj(sessions[c.session], c.pole_id)
            assert pole is not None and math.hypot(after.x - pole.x, after.y - pole.y) <= 3.5
            assert c.pole_id in c.poles_within_3m
    assert seen == set(MORE_CHANGE_KINDS)


def _size(v: np.ndarray) -> tuple[float, float]:
    return float(np.ptp(v[:, 2])), float(np.hypot(*np.ptp(v[:, :2], axis=0)))


@pytest.mark.parametrize("model", ["sign_square", "sign_round", "sign_tall", "sign_wide"])
def test_a_replaced_sign_gets_a_plate_of_another_shape_hung_as_high(model: str) -> None:
    from poleimage.sim.sessions import _replaced_sign

    mesh, info = ob.make_pole(model, (0.0, 0.0, 0.0), 0.3)
    sign = ob.SimObject(uid=1, kind="sign", x=0.0, y=0.0, z=0.0, footprint=0.3, mesh=mesh, pole=info)

    def top_plate(o: ob.SimObject) -> np.ndarray:
        m = o.mesh
        v = m.vertices[np.unique(m.triangles[ob.semantic(m.labels) == ob.TRAFFIC_SIGN])]
        out: np.ndarray = v[v[:, 2] >= v[:, 2].max() - 0.9]
        return out

    old = top_plate(sign)
    for seed in range(6):
        new = _replaced_sign(sign, np.random.default_rng(seed))
        assert new is not None
        plate = top_plate(new)
        assert plate[:, 2].max() == pytest.approx(old[:, 2].max(), abs=1e-9)
        # height and width (the plate's horizontal extent): not the old ones
        (h0, w0), (h1, w1) = (_size(v) for v in (old, plate))
        assert abs(h1 - h0) + abs(w1 - w0) > 0.05, (model, seed)
