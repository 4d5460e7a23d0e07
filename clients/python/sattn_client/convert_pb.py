"""Domain types to and from the gRPC messages (the one place of these conversions)."""

from __future__ import annotations

from .proto import predictor_pb2 as pb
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
    "frame_from_pb", "frame_to_pb", "prediction_from_pb", "prediction_to_pb", "session_from_pb",
    "session_to_pb", "update_from_pb", "window_from_pb", "window_to_pb",
]


def _pt(p: pb.Point) -> Point:
    return (p.x, p.y)


def window_to_pb(w: Window) -> pb.PredictRequest:
    return pb.PredictRequest(samples=w.samples, modes=w.modes, levels=w.levels, agents=[
        pb.AgentWindow(id=a.id, positions=[pb.Observation(missing=True) if p is None
                                           else pb.Observation(x=p[0], y=p[1])
                                           for p in a.positions])
        for a in w.agents])


def window_from_pb(m: pb.PredictRequest, max_positions: int | None = None) -> Window:
    """The window; with max_positions, each agent's first that many positions only (a server
    that refuses more than it takes need not convert them all)."""
    return Window(tuple(AgentWindow(a.id, tuple(
        None if o.missing else (o.x, o.y) for o in a.positions[:max_positions]))
        for a in m.agents), m.samples, m.modes, tuple(m.levels))


def frame_to_pb(f: Frame, session_id: str = "") -> pb.Frame:
    return pb.Frame(session_id=session_id, t=f.t, samples=f.samples, modes=f.modes,
                    levels=f.levels, detections=[
                        pb.Detection(id=d.id, x=d.x, y=d.y) for d in f.detections])


def frame_from_pb(m: pb.Frame) -> Frame:
    return Frame(m.t, tuple(Detection(d.id, d.x, d.y) for d in m.detections), m.samples,
                 m.modes, tuple(m.levels))


def _points(ps: tuple[Point, ...]) -> list[pb.Point]:
    return [pb.Point(x=x, y=y) for x, y in ps]


def prediction_to_pb(p: Prediction) -> pb.Prediction:
    return pb.Prediction(t0=p.t0, dt=p.dt, agents=[pb.AgentPrediction(
        id=a.id, t=a.t, mean=_points(a.mean), sigma=_points(a.sigma), rho=a.rho,
        samples=[pb.Trajectory(points=_points(s)) for s in a.samples],
        attention=dict(a.attention), modes=[pb.Mode(
            p=md.p, mean=_points(md.mean), sigma=_points(md.sigma), rho=md.rho)
            for md in a.modes], levels=[pb.Level(p=lv.p, scale=lv.scale) for lv in a.levels])
        for a in p.agents])


def prediction_from_pb(m: pb.Prediction) -> Prediction:
    return Prediction(m.t0, m.dt, tuple(AgentPrediction(
        a.id, tuple(a.t), tuple(_pt(q) for q in a.mean), tuple(_pt(q) for q in a.sigma),
        tuple(a.rho), tuple(tuple(_pt(q) for q in s.points) for s in a.samples),
        dict(a.attention), tuple(Mode(md.p, tuple(_pt(q) for q in md.mean),
                                      tuple(_pt(q) for q in md.sigma), tuple(md.rho))
                                 for md in a.modes),
        tuple(Level(lv.p, tuple(lv.scale)) for lv in a.levels)) for a in m.agents))


def session_to_pb(s: SessionInfo) -> pb.Session:
    m = pb.Session(session_id=s.session_id, t0=s.t0, steps=s.steps, tracks=[
        pb.Track(id=t.id, position=pb.Point(x=t.position[0], y=t.position[1]),
                 last_seen=t.last_seen, coasting=t.coasting) for t in s.tracks])
    if s.prediction is not None:
        m.prediction.CopyFrom(prediction_to_pb(s.prediction))
    m.quality.extend(pb.HorizonQuality(
        horizon=q.horizon, count=q.count, ade=q.ade, cv_ade=q.cv_ade,
        levels=[pb.LevelShare(p=lv.p, count=lv.count, share=lv.share) for lv in q.levels])
        for q in s.quality)
    return m


def session_from_pb(m: pb.Session) -> SessionInfo:
    tracks = tuple(Track(t.id, _pt(t.position), t.last_seen, t.coasting) for t in m.tracks)
    pred = prediction_from_pb(m.prediction) if m.HasField("prediction") else None
    quality = tuple(HorizonQuality(
        q.horizon, q.count, q.ade if q.HasField("ade") else None,
        q.cv_ade if q.HasField("cv_ade") else None,
        tuple(LevelShare(lv.p, lv.count, lv.share if lv.HasField("share") else None)
              for lv in q.levels)) for q in m.quality)
    return SessionInfo(m.session_id, m.t0 if m.HasField("t0") else None, m.steps, tracks, pred,
                       quality)


def update_from_pb(m: pb.SessionUpdate) -> SessionUpdate:
    return SessionUpdate(m.session_id, m.t, m.steps, prediction_from_pb(m.prediction))
