"""A session's live accuracy (`quality`): a real ETH/UCY test scene replayed frame by frame,
scored against an offline computation from the same frames and answered predictions."""

from __future__ import annotations

import time

import numpy as np
import pytest
from sattn.model.checkpoint import default_checkpoint
from sattn.model.data import load_split
from sattn.service.engine import Engine
from sattn.service.quality import Quality
from sattn_client import Client
from sattn_client.types import DT, HORIZON, Prediction

from sattn.defaults import CALIBRATION_STEP

from .conftest import Running, settings

LEVELS = (0.5, 0.9, 0.95)
FRAMES = 150  # 60 s of the scene


def _offline(scene_pos: np.ndarray, preds: list[Prediction]) -> dict[str, np.ndarray]:
    """Per horizon: count, the model's and constant velocity's summed errors; per level the
    predictions that asked for it and those inside its region; from the frames alone."""
    t_count = len(preds)
    count, err, cv_err = np.zeros(HORIZON), np.zeros(HORIZON), np.zeros(HORIZON)
    n_asked = {p: np.zeros(HORIZON) for p in LEVELS}
    n_in = {p: np.zeros(HORIZON) for p in LEVELS}
    present = ~np.isnan(scene_pos[..., 0])
    for k, pred in enumerate(preds):
        for a in pred.agents:
            j = int(a.id)
            if k == 0 or not (present[k, j] and present[k - 1, j]):
                continue  # not detected now, or no velocity: not scored
            v = (scene_pos[k, j] - scene_pos[k - 1, j]) / DT
            for h in range(1, HORIZON + 1):
                if k + h >= t_count or not present[k + h, j]:
                    continue
                truth = scene_pos[k + h, j]
                mean = np.array(a.mean[h - 1])
                count[h - 1] += 1
                err[h - 1] += np.linalg.norm(truth - mean)
                cv_err[h - 1] += np.linalg.norm(truth - (scene_pos[k, j] + v * DT * h))
                sx, sy = a.sigma[h - 1]
                r = a.rho[h - 1]
                dx, dy = (truth - mean) / (sx, sy)
                m = np.sqrt((dx * dx + dy * dy - 2 * r * dx * dy) / (1 - r * r))
                for lv in a.levels:
                    n_asked[lv.p][h - 1] += 1
                    n_in[lv.p][h - 1] += m <= lv.scale[h - 1]
    return {"count": count, "err": err, "cv_err": cv_err,
            **{f"asked{p}": n_asked[p] for p in LEVELS}, **{f"in{p}": n_in[p] for p in LEVELS}}


def test_quality_of_a_replayed_test_scene_agrees_with_an_offline_computation(server):
    (scene,) = load_split("eth", "test")
    pos = scene.positions[:FRAMES]
    preds = []
    with Client(server.url) as rest, rest.session() as s, \
            Client(f"grpc://{server.target}") as rpc:
        for k in range(FRAMES):  # at the data's own times; the first 20 ask for 0.9 alone
            levels = (0.9,) if k < 20 else LEVELS
            dets = [(str(j), float(x), float(y)) for j, (x, y) in enumerate(pos[k])
                    if not np.isnan(x)]
            u = s.push(DT * k, dets, levels=levels)
            assert abs(u.prediction.t0 - DT * k) < 1e-9
            preds.append(u.prediction)
        info, info_rpc = s.info(), rpc.get_session(s.session_id)
        body = server.http.get(f"/v1/sessions/{s.session_id}").json()  # the REST body itself
    assert info.quality == info_rpc.quality  # both wires, the same numbers
    want = _offline(pos, preds)
    q = info.quality
    assert [h.horizon for h in q] == pytest.approx([DT * (i + 1) for i in range(HORIZON)])
    np.testing.assert_array_equal([h.count for h in q], want["count"])
    assert min(want["count"]) > 50  # (enough of the scene to mean something)
    np.testing.assert_allclose([h.ade for h in q], want["err"] / want["count"], rtol=1e-9)
    np.testing.assert_allclose([h.cv_ade for h in q], want["cv_err"] / want["count"], rtol=1e-9)
    assert [lv.p for lv in q[0].levels] == [0.9, 0.5, 0.95]  # in the order first asked
    for h, row in enumerate(q):
        for lv in row.levels:
            assert lv.count == want[f"asked{lv.p}"][h]
            assert lv.share == pytest.approx(want[f"in{lv.p}"][h] / lv.count, abs=1e-12)
    assert q[0].levels[0].count > q[0].levels[1].count  # 0.9 was asked of more frames
    # the REST body carries it as the SDK read it
    assert body["quality"][11]["count"] == q[11].count
    assert body["quality"][11]["ade"] == q[11].ade


def test_a_new_session_has_counted_nothing(server):
    with Client(server.url) as rest, rest.session() as s:
        s.push(0.0, [("a", 0.0, 0.0)])
        q = s.info().quality
    assert len(q) == HORIZON and all(h.count == 0 and h.ade is None for h in q)


def test_quality_keeps_at_most_12_steps_and_a_step_costs_little():
    """Ten pedestrians walking straight: constant velocity is exact; memory stays bounded."""
    q, n = Quality(), 10
    ids = [f"p{i}" for i in range(n)]
    vel = np.stack([np.linspace(-1, 1, n), np.ones(n)], -1)  # (n, 2) m/s
    sigma, rho = np.full((HORIZON, n, 2), 0.3), np.zeros((HORIZON, n))
    scale = np.ones((3, HORIZON))
    spent = []
    for step in range(200):
        xy = vel * DT * step
        mean = xy[None] + vel[None] * DT * np.arange(1, HORIZON + 1)[:, None, None] + 0.1
        t = time.perf_counter()
        q.step(step, ids, xy, mean, sigma, rho, LEVELS, scale)
        spent.append(time.perf_counter() - t)
        assert len(np.unique(q._step)) <= HORIZON
    r = q.report()
    assert all(h.count == (200 - 1 - (i + 1)) * n for i, h in enumerate(r))
    assert all(h.cv_ade == pytest.approx(0, abs=1e-9) for h in r)
    assert all(h.ade == pytest.approx(0.1 * np.sqrt(2)) for h in r)
    print(f"median step {1e3 * np.median(spent):.3f} ms for {n} pedestrians")
    for step in range(200, 600):  # a tracker that renames everyone at every step
        q.step(step, [f"{step}-{i}" for i in range(n)], vel * DT * step)
    assert len(q._keys) <= 1024 + n
    assert np.median(spent) < 1e-3


def _replay(server: Running, pos: np.ndarray, levels: tuple[float, ...]) -> list[Prediction]:
    """Every frame of a scene (T, P, 2) pushed at its own time, each answer's prediction."""
    preds = []
    with Client(server.url) as rest, rest.session() as s:
        for k in range(len(pos)):
            dets = [(str(j), float(x), float(y)) for j, (x, y) in enumerate(pos[k])
                    if not np.isnan(x)]
            preds.append(s.push(DT * k, dets, levels=levels).prediction)
    return preds


def _shares(pos: np.ndarray, preds: list[Prediction], after_s: float
            ) -> dict[tuple[float, int], float]:
    """(level, steps ahead) -> the share of true positions inside the answered regions of the
    predictions made after `after_s` (of pedestrians detected then, and at the step before)."""
    inside: dict[tuple[float, int], list[bool]] = {}
    present = ~np.isnan(pos[..., 0])
    for k, pred in enumerate(preds):
        if DT * k < after_s - 1e-9:
            continue
        for a in pred.agents:
            j = int(a.id)
            if not (present[k, j] and present[k - 1, j]):
                continue
            for h in range(1, HORIZON + 1):
                if k + h >= len(preds) or not present[k + h, j]:
                    continue
                dx, dy = (pos[k + h, j] - a.mean[h - 1]) / a.sigma[h - 1]
                r = a.rho[h - 1]
                m = np.sqrt((dx * dx + dy * dy - 2 * r * dx * dy) / (1 - r * r))
                for lv in a.levels:
                    inside.setdefault((lv.p, h), []).append(bool(m <= lv.scale[h - 1]))
    return {key: float(np.mean(v)) for key, v in inside.items()}


@pytest.mark.parametrize("fold", ["zara1", "univ"])
def test_online_regions_hold_their_level_on_a_held_out_scene(fold):
    """The fold's checkpoint (its factors fitted on the other four scenes) on its own test
    scene: after the first 60 s, the session's online regions for p = 0.9 hold within 3 points
    at 1.2, 2.4 and 4.8 s ahead; the checkpoint's factors alone (calibration off) do not."""
    engine = Engine.load(default_checkpoint(fold), "cpu")
    pos = load_split(fold, "test")[-1].positions
    assert engine.levels is not None
    fitted = np.array(engine.levels.at(LEVELS))  # (3, 12) the checkpoint's
    got, last = {}, {}
    for step in (0.0, CALIBRATION_STEP):
        r = Running(settings(calibration_step=step), engine)
        try:
            preds = _replay(r, pos, LEVELS)
        finally:
            r.close()
        got[step] = _shares(pos, preds, 60.0)
        final = next(p for p in reversed(preds) if p.agents)
        last[step] = np.array([lv.scale for lv in final.agents[0].levels])
    # off: the checkpoint's factors throughout; on: the session's own
    np.testing.assert_allclose(last[0.0], fitted, rtol=1e-12)
    assert np.abs(np.log(last[CALIBRATION_STEP] / fitted)).max() > 0.05
    for step, shares in got.items():
        print(fold, "step", step, {f"{p}@{0.4 * h:.1f}s": round(100 * shares[p, h], 1)
                                    for p in LEVELS for h in (3, 6, 12)})
    for h in (3, 6, 12):
        assert abs(got[CALIBRATION_STEP][0.9, h] - 0.9) <= 0.03
    assert max(abs(got[0.0][0.9, h] - 0.9) for h in (3, 6, 12)) > 0.03


def test_the_servers_metrics_count_what_its_sessions_scored(make_server):
    """Two sessions of one server: /metrics sums their matured predictions and misses."""
    r = make_server()
    (scene,) = load_split("eth", "test")
    infos = []
    for part in (scene.positions[:40], scene.positions[200:240]):
        with Client(r.url) as rest, rest.session() as s:
            for k in range(len(part)):
                dets = [(str(j), float(x), float(y)) for j, (x, y) in enumerate(part[k])
                        if not np.isnan(x)]
                s.push(DT * k, dets, levels=(0.9,) if k % 2 else (0.5, 0.9))
            infos.append(s.info())
    for h, label in ((2, "1.2"), (5, "2.4"), (11, "4.8")):
        count = sum(i.quality[h].count for i in infos)
        assert count > 0
        assert r.metric(f'sattn_predictions_matured_total{{horizon="{label}"}}') == count
        for j, p in enumerate((0.9, 0.5)):
            shares = [i.quality[h].levels[j] for i in infos]
            asked = sum(lv.count for lv in shares)
            missed = sum(lv.count - round(lv.share * lv.count) for lv in shares if lv.count)
            assert r.metric(f'sattn_level_predictions_matured_total{{horizon="{label}",'
                            f'level="{p:g}"}}') == asked
            assert r.metric(f'sattn_level_misses_total{{horizon="{label}",'
                            f'level="{p:g}"}}') == missed
