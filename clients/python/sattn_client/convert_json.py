"""Domain types to and from the REST API's JSON (the one place of these conversions)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from .types import (
    AgentPrediction,
    AgentWindow,
    Detection,
    Frame,
    HorizonQuality,
    Level,
    LevelShare,
    Mode,
    Point,
    Prediction,
    SessionInfo,
    SessionUpdate,
    Track,
    Window,
)

__all__ = [
    "frame_to_json", "prediction_from_json", "prediction_to_json", "session_from_json",
    "session_to_json", "update_from_json", "window_from_agents",
    "window_to_json", "detections_from_json",
]


def _pt(p: Any) -> Point:
    return (float(p[0]), float(p[1]))


def window_to_json(w: Window) -> dict[str, Any]:
    return {"agents": [{"id": a.id, "positions": [list(p) if p is not None else None
                                                  for p in a.positions]} for a in w.agents],
            "samples": w.samples, "modes": w.modes, **_asked(w.levels)}


def frame_to_json(f: Frame) -> dict[str, Any]:
    return {"t": f.t, "detections": [{"id": d.id, "x": d.x, "y": d.y} for d in f.detections],
            "samples": f.samples, "modes": f.modes, **_asked(f.levels)}


def _asked(levels: tuple[float, ...]) -> dict[str, Any]:
    """levels, when any are asked for (a server without them takes the request as before)."""
    return {"levels": list(levels)} if levels else {}


def prediction_to_json(p: Prediction) -> dict[str, Any]:
    return {"t0": p.t0, "dt": p.dt, "agents": [
        {"id": a.id, "t": list(a.t), "mean": [list(q) for q in a.mean],
         "sigma": [list(q) for q in a.sigma], "rho": list(a.rho),
         "samples": [[list(q) for q in s] for s in a.samples], "attention": dict(a.attention),
         "modes": [{"p": md.p, "mean": [list(q) for q in md.mean],
                    "sigma": [list(q) for q in md.sigma], "rho": list(md.rho)}
                   for md in a.modes],
         "levels": [{"p": lv.p, "scale": list(lv.scale)} for lv in a.levels]}
        for a in p.agents]}


def prediction_from_json(d: dict[str, Any]) -> Prediction:
    return Prediction(float(d["t0"]), float(d["dt"]), tuple(
        AgentPrediction(
            str(a["id"]), tuple(float(x) for x in a["t"]), tuple(_pt(q) for q in a["mean"]),
            tuple(_pt(q) for q in a["sigma"]), tuple(float(r) for r in a["rho"]),
            tuple(tuple(_pt(q) for q in s) for s in a.get("samples", ())),
            {str(k): float(v) for k, v in a.get("attention", {}).items()},
            tuple(Mode(float(md["p"]), tuple(_pt(q) for q in md["mean"]),
                       tuple(_pt(q) for q in md["sigma"]), tuple(float(r) for r in md["rho"]))
                  for md in a.get("modes", ())),
            tuple(Level(float(lv["p"]), tuple(float(k) for k in lv["scale"]))
                  for lv in a.get("levels", ())))
        for a in d["agents"]))


def session_to_json(s: SessionInfo) -> dict[str, Any]:
    return {"session_id": s.session_id, "t0": s.t0, "steps": s.steps,
            "tracks": [{"id": t.id, "position": list(t.position), "last_seen": t.last_seen,
                        "coasting": t.coasting} for t in s.tracks],
            "prediction": prediction_to_json(s.prediction) if s.prediction else None,
            "quality": [quality_to_json(q) for q in s.quality]}


def quality_to_json(q: HorizonQuality) -> dict[str, Any]:
    return {"horizon": q.horizon, "count": q.count, "ade": q.ade, "cv_ade": q.cv_ade,
            "levels": [{"p": lv.p, "count": lv.count, "share": lv.share} for lv in q.levels]}


def quality_from_json(d: dict[str, Any]) -> HorizonQuality:
    opt = lambda x: None if x is None else float(x)  # noqa: E731
    return HorizonQuality(float(d["horizon"]), int(d["count"]), opt(d.get("ade")),
                          opt(d.get("cv_ade")), tuple(
                              LevelShare(float(lv["p"]), int(lv["count"]), opt(lv.get("share")))
                              for lv in d.get("levels", ())))


def session_from_json(d: dict[str, Any]) -> SessionInfo:
    tracks = tuple(Track(str(t["id"]), _pt(t["position"]), float(t["last_seen"]),
                         bool(t["coasting"])) for t in d["tracks"])
    p = d.get("prediction")
    t0 = None if d.get("t0") is None else float(d["t0"])
    return SessionInfo(str(d["session_id"]), t0, int(d["steps"]), tracks,
                       prediction_from_json(p) if p else None,
                       tuple(quality_from_json(q) for q in d.get("quality", ())))


def update_from_json(d: dict[str, Any]) -> SessionUpdate:
    return SessionUpdate(str(d["session_id"]), float(d["t"]), int(d["steps"]),
                         prediction_from_json(d))


def detections_from_json(items: list[dict[str, Any]]) -> tuple[Detection, ...]:
    return tuple(Detection(str(i["id"]), float(i["x"]), float(i["y"])) for i in items)


def window_from_agents(agents: list[dict[str, Any]], samples: int, modes: int = 0,
                       levels: Sequence[float] = ()) -> Window:
    return Window(tuple(AgentWindow(str(a["id"]), tuple(
        None if p is None else _pt(p) for p in a["positions"])) for a in agents), samples, modes,
        tuple(levels))
