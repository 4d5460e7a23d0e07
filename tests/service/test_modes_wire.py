"""Modes on the wire: a server whose model has the modes head, over REST, gRPC and the SDK."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch
from sattn.model.baselines import build_model
from sattn.model.checkpoint import default_checkpoint, save_checkpoint
from sattn.model.network import ModelConfig
from sattn.service.engine import Engine
from sattn_client import Client, InvalidArgument

from .conftest import Running, settings

WINDOW = {"agents": [
    {"id": "a", "positions": [[0.4 * k, 0.0] for k in range(8)]},
    {"id": "b", "positions": [[3.0, 0.3 * k] for k in range(8)]},
    {"id": "c", "positions": [[1.0, 2.0]] * 7 + [[1.01, 2.0]]}]}


ELLIPSE_SCALE = np.linspace(0.3, 0.9, 12)  # the checkpoint's calibration, per step


@pytest.fixture(scope="module")
def modes_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Running]:
    torch.manual_seed(0)
    model = build_model(ModelConfig(head="modes", agent_frame=True, modes=4, anchor_bins=2,
                                    ellipse_scale=tuple(ELLIPSE_SCALE)))
    with torch.no_grad():
        for p in model.modes_head.parameters():
            p.add_(torch.randn_like(p) * 0.05)
        model.modes_head.set_anchors(torch.tensor([0.0, 0.2, math.inf]),
                                     torch.randn(2, 4, 12, 2) * 0.5)
    path = Path(tmp_path_factory.mktemp("modes")) / "modes.pt"
    save_checkpoint(path, model, fold="test")
    r = Running(settings(), Engine.load(path, "cpu"))
    yield r
    r.close()


def test_modes_come_most_probable_first_and_agree_on_both_transports(modes_server):
    s = modes_server
    body = s.http.post("/v1/predict", json={**WINDOW, "modes": 3, "samples": 5}).json()
    for a in body["agents"]:
        assert len(a["modes"]) == 3 and len(a["samples"]) == 5
        ps = [m["p"] for m in a["modes"]]
        assert ps == sorted(ps, reverse=True) and 0 < sum(ps) <= 1 + 1e-6
        for m in a["modes"]:
            assert len(m["mean"]) == len(m["sigma"]) == len(m["rho"]) == 12
    with Client(s.url) as rest, Client(f"grpc://{s.target}") as rpc:
        window = {a["id"]: a["positions"] for a in WINDOW["agents"]}
        p_rest, p_rpc = rest.predict(window, modes=4), rpc.predict(window, modes=4)
    for a_rest, a_rpc in zip(p_rest.agents, p_rpc.agents, strict=True):
        assert len(a_rest.modes) == 4
        assert sum(m.p for m in a_rest.modes) == pytest.approx(1.0, abs=1e-5)  # all K
        for m1, m2 in zip(a_rest.modes, a_rpc.modes, strict=True):
            np.testing.assert_allclose(m1.mean, m2.mean, atol=1e-6)
            np.testing.assert_allclose(m1.sigma, m2.sigma, atol=1e-6)
            assert m1.p == pytest.approx(m2.p, abs=1e-7)
    # the REST body and the SDK agree with the numbers of the first call too
    first = body["agents"][0]["modes"][0]
    np.testing.assert_allclose(p_rest.agents[0].modes[0].mean, first["mean"], atol=1e-6)


@pytest.fixture(scope="module")
def rollout_server() -> Iterator[Running]:
    r = Running(settings(), Engine.load(default_checkpoint("all", head="rollout"), "cpu"))
    yield r
    r.close()


def test_asking_for_more_modes_than_the_model_has_is_refused(modes_server, rollout_server):
    r = modes_server.http.post("/v1/predict", json={**WINDOW, "modes": 5})
    assert r.status_code == 422 and r.json()["field"] == "modes"
    r = rollout_server.http.post("/v1/predict", json={**WINDOW, "modes": 1})
    assert r.status_code == 422 and "no modes head" in r.json()["detail"]
    with Client(f"grpc://{rollout_server.target}") as c, pytest.raises(InvalidArgument) as e:
        c.predict({"a": [[0.0, 0.0]]}, modes=2)
    assert e.value.field == "modes"
    body = rollout_server.http.post("/v1/predict", json=WINDOW).json()
    assert body["agents"][0]["modes"] == []


def test_the_served_model_answers_its_twenty_modes(server):
    body = server.http.post("/v1/predict", json={**WINDOW, "modes": 20}).json()
    for a in body["agents"]:
        p = [m["p"] for m in a["modes"]]
        assert len(p) == 20 and p == sorted(p, reverse=True)
        assert sum(p) == pytest.approx(1.0, abs=1e-5)


def test_a_session_frame_asks_for_modes_like_samples(modes_server):
    with Client(f"grpc://{modes_server.target}") as c, c.session() as sess:
        for k in range(9):
            u = sess.push(0.4 * k, [("a", 0.4 * k, 0.0), ("b", 3.0, 0.3 * k)],
                          modes=2 if k == 8 else 0)
            assert all(len(a.modes) == (2 if k == 8 else 0) for a in u.prediction.agents)
    top = u.prediction.agents[0]
    assert top.modes[0].p >= top.modes[1].p
    # the most-likely future's Gaussian is the whole mixture's second moment about it, its
    # sigmas times the checkpoint's ellipse_scale
    with Client(f"grpc://{modes_server.target}") as c:
        a = c.predict({w["id"]: w["positions"] for w in WINDOW["agents"]}, modes=4).agents[0]
    mean = np.array(a.mean)  # (S, 2)
    p = np.array([m.p for m in a.modes])[:, None]  # (K, 1)
    mu, sd = np.array([m.mean for m in a.modes]), np.array([m.sigma for m in a.modes])
    r = np.array([m.rho for m in a.modes])  # (K, S)
    d = mu - mean
    var = (p[..., None] * (sd**2 + d**2)).sum(0)  # (S, 2)
    cov = (p * (r * sd[..., 0] * sd[..., 1] + d[..., 0] * d[..., 1])).sum(0)  # (S,)
    np.testing.assert_allclose(a.sigma, ELLIPSE_SCALE[:, None] * np.sqrt(var), rtol=1e-4,
                               atol=1e-6)
    np.testing.assert_allclose(a.rho, cov / np.sqrt(var).prod(-1), atol=1e-4)
    assert (np.array(a.sigma) / ELLIPSE_SCALE[:, None] >= sd.min(0) - 1e-6).all()  # unscaled, never
    # tighter than every mode
