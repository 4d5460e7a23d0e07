"""ROS 2 messages in and out of a sattn session, with no ROS install (the rosbags typestore): what
`sattn replay` runs on each message of a bag, and what a live ROS 2 node would call.

In: tracked people as `vision_msgs/Detection3DArray` (a detection's `id` is its track id),
`autoware_perception_msgs/TrackedObjects` (pedestrians by classification; the UUID is the track
id) or `people_msgs/People` (the name is the track id), in any frame that /tf and /tf_static
connect to the fixed one (2D: x, y and yaw, interpolated at the detection's stamp). Out, at each
0.4 s grid step the detections complete: `autoware_perception_msgs/PredictedObjects` (the modes
as predicted paths) and `visualization_msgs/MarkerArray` (most-likely path, 1-sigma ellipses,
attention), in the fixed frame, stamped with the stamp of the detections they answer.

The messages are read by attribute, so rclpy's message objects work as well as rosbags' own.
"""

from __future__ import annotations

import asyncio
import bisect
import colorsys
import math
import struct
import uuid
import zlib
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore
from sattn_client.errors import SattnError
from sattn_client.types import DT, Detection, Frame, Prediction

__all__ = ["ELLIPSE_S", "INPUTS", "MARKERS", "MAX_PATHS", "PREDICTED", "Converter", "Output",
           "Person", "TfBuffer", "UnknownFrame", "people_of", "typestore"]

VISION = "vision_msgs/msg/Detection3DArray"
AUTOWARE = "autoware_perception_msgs/msg/TrackedObjects"
PEOPLE = "people_msgs/msg/People"
INPUTS = (VISION, AUTOWARE, PEOPLE)
TF = "tf2_msgs/msg/TFMessage"
PREDICTED = "autoware_perception_msgs/msg/PredictedObjects"
MARKERS = "visualization_msgs/msg/MarkerArray"

MAX_PATHS = 10  # predicted paths per object (the bound of autoware_auto's PredictedPath[<=10])
ELLIPSE_S = (1.2, 2.4, 4.8)  # seconds ahead of the ellipses drawn (steps 3, 6 and 12)
PEDESTRIAN = 7  # autoware ObjectClassification.PEDESTRIAN
PERSON_M = (0.6, 0.6, 1.7)  # a people_msgs person's cylinder (diameter, diameter, height)
ID_SPACE = uuid.uuid5(uuid.NAMESPACE_URL, "sattn/track")  # UUIDs of track ids that are not one

# The definitions the ROS 2 typestore lacks, as their packages' .msg files have them (ROS 2
# branches; autoware_perception_msgs as of its unbounded sequences, the same bytes on the wire as
# the bounded autoware_auto ones).
MSG_DEFS = {
    "vision_msgs/msg/ObjectHypothesis": "string class_id\nfloat64 score",
    "vision_msgs/msg/ObjectHypothesisWithPose":
        "vision_msgs/ObjectHypothesis hypothesis\ngeometry_msgs/PoseWithCovariance pose",
    "vision_msgs/msg/BoundingBox3D": "geometry_msgs/Pose center\ngeometry_msgs/Vector3 size",
    "vision_msgs/msg/Detection3D":
        "std_msgs/Header header\nvision_msgs/ObjectHypothesisWithPose[] results\n"
        "vision_msgs/BoundingBox3D bbox\nstring id",
    VISION: "std_msgs/Header header\nvision_msgs/Detection3D[] detections",
    "autoware_perception_msgs/msg/ObjectClassification":
        "uint8 UNKNOWN=0\nuint8 CAR=1\nuint8 TRUCK=2\nuint8 BUS=3\nuint8 TRAILER=4\n"
        "uint8 MOTORCYCLE=5\nuint8 BICYCLE=6\nuint8 PEDESTRIAN=7\nuint8 ANIMAL=8\nuint8 HAZARD=9\n"
        "uint8 OVER_DRIVABLE=10\nuint8 UNDER_DRIVABLE=11\nuint8 label\nfloat32 probability",
    "autoware_perception_msgs/msg/Shape":
        "uint8 BOUNDING_BOX=0\nuint8 CYLINDER=1\nuint8 POLYGON=2\nuint8 type\n"
        "geometry_msgs/Polygon footprint\ngeometry_msgs/Vector3 dimensions",
    "autoware_perception_msgs/msg/TrackedObjectKinematics":
        "uint8 UNAVAILABLE=0\nuint8 SIGN_UNKNOWN=1\nuint8 AVAILABLE=2\n"
        "geometry_msgs/PoseWithCovariance pose_with_covariance\n"
        "geometry_msgs/TwistWithCovariance twist_with_covariance\n"
        "geometry_msgs/AccelWithCovariance acceleration_with_covariance\n"
        "uint8 orientation_availability\nbool is_stationary",
    "autoware_perception_msgs/msg/TrackedObject":
        "unique_identifier_msgs/UUID object_id\nfloat32 existence_probability\n"
        "autoware_perception_msgs/ObjectClassification[] classification\n"
        "autoware_perception_msgs/TrackedObjectKinematics kinematics\n"
        "autoware_perception_msgs/Shape shape",
    AUTOWARE: "std_msgs/Header header\nautoware_perception_msgs/TrackedObject[] objects",
    "autoware_perception_msgs/msg/PredictedPath":
        "geometry_msgs/Pose[] path\nbuiltin_interfaces/Duration time_step\nfloat32 confidence",
    "autoware_perception_msgs/msg/PredictedObjectKinematics":
        "geometry_msgs/PoseWithCovariance initial_pose_with_covariance\n"
        "geometry_msgs/TwistWithCovariance initial_twist_with_covariance\n"
        "geometry_msgs/AccelWithCovariance initial_acceleration_with_covariance\n"
        "autoware_perception_msgs/PredictedPath[] predicted_paths",
    "autoware_perception_msgs/msg/PredictedObject":
        "unique_identifier_msgs/UUID object_id\nfloat32 existence_probability\n"
        "autoware_perception_msgs/ObjectClassification[] classification\n"
        "autoware_perception_msgs/PredictedObjectKinematics kinematics\n"
        "autoware_perception_msgs/Shape shape",
    PREDICTED: "std_msgs/Header header\nautoware_perception_msgs/PredictedObject[] objects",
    "people_msgs/msg/Person":
        "string name\ngeometry_msgs/Point position\ngeometry_msgs/Point velocity\n"
        "float64 reliability\nstring[] tagnames\nstring[] tags",
    PEOPLE: "std_msgs/Header header\npeople_msgs/Person[] people",
}


def typestore() -> Typestore:
    """ROS 2 Humble's types (Jazzy's are the same for these) and those of MSG_DEFS."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    types: dict[str, Any] = {}
    for name, text in MSG_DEFS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


Pose2 = tuple[float, float, float]  # x, y metres, yaw radians: parent_T_child in the plane


def _compose(a: Pose2, b: Pose2) -> Pose2:
    c, s = math.cos(a[2]), math.sin(a[2])
    return a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], a[2] + b[2]


def _inverse(a: Pose2) -> Pose2:
    c, s = math.cos(a[2]), math.sin(a[2])
    return -c * a[0] - s * a[1], s * a[0] - c * a[1], -a[2]


def _yaw(q: Any) -> float:
    return math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _ns(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


class UnknownFrame(ValueError):
    """A frame that /tf and /tf_static never connect to the fixed frame."""


@dataclass
class _Edge:
    parent: str
    times: list[int] = field(default_factory=list)  # ns, sorted
    poses: list[Pose2] = field(default_factory=list)
    static: bool = False


class TfBuffer:
    """The transforms of /tf and /tf_static, looked up in the plane at a stamp: linear between
    the two transforms either side of it (yaw the short way round), never extrapolated."""

    def __init__(self) -> None:
        self._edges: dict[str, _Edge] = {}  # child frame -> its edge to its parent

    def add(self, msg: Any, static: bool = False) -> None:
        """A tf2_msgs/TFMessage (from /tf_static: static)."""
        for tr in msg.transforms:
            child, parent = tr.child_frame_id.lstrip("/"), tr.header.frame_id.lstrip("/")
            t, r = tr.transform.translation, tr.transform.rotation
            pose = (float(t.x), float(t.y), _yaw(r))
            edge = self._edges.get(child)
            if edge is None or edge.parent != parent or static != edge.static:
                edge = self._edges[child] = _Edge(parent, static=static)
            if static:
                edge.times, edge.poses = [0], [pose]
                continue
            k = bisect.bisect_right(edge.times, ns := _ns(tr.header.stamp))
            edge.times.insert(k, ns)
            edge.poses.insert(k, pose)

    @property
    def frames(self) -> set[str]:
        return set(self._edges) | {e.parent for e in self._edges.values()}

    def _up(self, frame: str) -> list[str]:
        """frame and its ancestors up to its root."""
        chain = [frame]
        while (e := self._edges.get(chain[-1])) is not None and len(chain) <= len(self._edges):
            chain.append(e.parent)
        return chain

    def _at(self, child: str, t: int) -> Pose2 | None:
        e = self._edges[child]
        if e.static:
            return e.poses[0]
        k = bisect.bisect_left(e.times, t)
        if k < len(e.times) and e.times[k] == t:
            return e.poses[k]
        if k == 0 or k == len(e.times):
            return None  # before the first or after the last transform: not known
        t0, t1, a, b = e.times[k - 1], e.times[k], e.poses[k - 1], e.poses[k]
        w = (t - t0) / (t1 - t0)
        return (a[0] + w * (b[0] - a[0]), a[1] + w * (b[1] - a[1]), a[2] + w * _wrap(b[2] - a[2]))

    def lookup(self, target: str, source: str, t: int) -> Pose2 | None:
        """target_T_source at stamp t (ns); None where a transform on the way is not known at t.
        UnknownFrame where the two frames are not connected at all."""
        if target == source:
            return 0.0, 0.0, 0.0
        up_s, up_t = self._up(source), self._up(target)
        if up_s[-1] != up_t[-1]:
            known = ", ".join(sorted(self.frames)) or "none"
            raise UnknownFrame(f"frame {source!r} is not connected to the fixed frame {target!r} "
                               f"by /tf and /tf_static (their frames: {known}); pick the fixed "
                               "frame with --fixed-frame")
        common = next(f for f in up_s if f in set(up_t))
        poses = []
        for chain in (up_s, up_t):  # common_T_source, common_T_target
            pose: Pose2 = (0.0, 0.0, 0.0)
            for child in chain[:chain.index(common)]:
                step = self._at(child, t)
                if step is None:
                    return None
                pose = _compose(step, pose)
            poses.append(pose)
        return _compose(_inverse(poses[1]), poses[0])


@dataclass(frozen=True)
class Person:
    """One tracked person of a message, in the message's frame: id, x, y (m), shape (type of
    autoware's Shape, dimensions (m), footprint points)."""

    id: str
    x: float
    y: float
    shape: tuple[int, tuple[float, float, float], tuple[tuple[float, float, float], ...]]


def people_of(msgtype: str, msg: Any, skipped: Counter[str]) -> list[Person]:
    """The tracked people of one input message; what is not one is counted in `skipped`."""
    out = []
    if msgtype == VISION:
        for d in msg.detections:
            if not d.id:
                skipped["detection without an id"] += 1
                continue
            p, s = d.bbox.center.position, d.bbox.size
            out.append(Person(d.id, float(p.x), float(p.y),
                              (0, (float(s.x), float(s.y), float(s.z)), ())))
    elif msgtype == AUTOWARE:
        for o in msg.objects:
            best = max(o.classification, key=lambda c: c.probability, default=None)
            if best is None or best.label != PEDESTRIAN:
                skipped["not a pedestrian"] += 1
                continue
            p, sh = o.kinematics.pose_with_covariance.pose.position, o.shape
            out.append(Person(
                bytes(bytearray(o.object_id.uuid)).hex(), float(p.x), float(p.y),
                (int(sh.type), (float(sh.dimensions.x), float(sh.dimensions.y),
                                float(sh.dimensions.z)),
                 tuple((float(q.x), float(q.y), float(q.z)) for q in sh.footprint.points))))
    elif msgtype == PEOPLE:
        for q in msg.people:
            if not q.name:
                skipped["person without a name"] += 1
                continue
            out.append(Person(q.name, float(q.position.x), float(q.position.y),
                              (1, PERSON_M, ())))
    else:
        raise ValueError(f"{msgtype} is not an input type ({', '.join(INPUTS)})")
    return out


@dataclass(frozen=True)
class Output:
    """The messages of one grid step, stamped (ns) with the detections that completed it."""

    stamp_ns: int
    predicted: bytes  # autoware_perception_msgs/PredictedObjects, serialized (CDR)
    markers: bytes  # visualization_msgs/MarkerArray, serialized (CDR)
    prediction: Prediction  # the session's, in the fixed frame


class Converter:
    """One crowd session of an in-process sattn core, fed one input message at a time."""

    def __init__(self, predictor: Any, fixed_frame: str = "odom", paths: int = MAX_PATHS,
                 tf: TfBuffer | None = None) -> None:
        """predictor: a sattn.service.core.Predictor, not yet started (see Converter.load)."""
        if not 1 <= paths <= MAX_PATHS:
            raise ValueError(f"--paths must be 1 to {MAX_PATHS}, not {paths}")
        self.core = predictor
        self.fixed = fixed_frame.lstrip("/")
        self.modes = min(paths, predictor.limits.modes_max)  # 0: one path, the most likely
        self.tf = tf if tf is not None else TfBuffer()
        self.skipped: Counter[str] = Counter()  # detections left out, by why
        self.refused: Counter[str] = Counter()  # messages the session refused, by why
        self.tracked: set[str] = set()
        self.steps = 0
        self._shapes: dict[str, Any] = {}  # track id -> its latest Person.shape
        self._last_t: float | None = None
        self._loop = asyncio.new_event_loop()
        self._loop.run_until_complete(predictor.start())
        self._session = predictor.create_session().session_id
        self._steps = 0

    @classmethod
    def load(cls, model: str | Path | None = None, device: str = "cpu", threads: int = 0,
             **kw: Any) -> Converter:
        """A converter over its own core and engine (model: a checkpoint, default the shipped
        all-scenes one); kw as Converter's."""
        from sattn.service.core import Predictor
        from sattn.service.engine import Engine
        from sattn.service.settings import Settings

        settings = Settings.model_validate({"batch_wait_ms": 0, "log_level": "warning",
                                            "session_ttl_s": 86400, "max_agents": 4096,
                                            "device": device, "threads": threads,
                                            **({"model": model} if model else {})})
        engine = Engine.load(settings.model, settings.device, settings.threads)
        engine.warm_up()
        return cls(Predictor(engine, settings, modes_max=engine.modes_max), **kw)

    def close(self) -> None:
        self._loop.run_until_complete(self.core.stop())
        self._loop.close()

    def on_tf(self, msg: Any, static: bool = False) -> None:
        self.tf.add(msg, static)

    def on_message(self, msgtype: str, msg: Any) -> Output | None:
        """Feed one input message; the grid step's messages when it completed one (else None).
        UnknownFrame for a frame /tf never connects to the fixed one."""
        stamp, frame = _ns(msg.header.stamp), msg.header.frame_id.lstrip("/")
        people = people_of(msgtype, msg, self.skipped)
        pose = self.tf.lookup(self.fixed, frame, stamp)
        if pose is None:
            self.skipped["no transform to the fixed frame at its stamp"] += len(people)
            return None
        t = stamp * 1e-9
        if self._last_t is not None and t <= self._last_t:
            self.refused["stamp not after the previous message's"] += 1
            return None
        dets = []
        for p in people:
            x, y, _ = _compose(pose, (p.x, p.y, 0.0))
            if not (math.isfinite(x) and math.isfinite(y)):
                self.skipped["position not finite (NaN or inf)"] += 1
                continue
            dets.append(Detection(p.id, x, y))
            self._shapes[p.id] = p.shape
        try:
            update = self._loop.run_until_complete(self.core.push(
                self._session, Frame(t, tuple(dets), 0, self.modes)))
        except SattnError as err:
            self.refused[f"refused by the session: {err.code}"
                         + (f" on {err.field}" if err.field else "")] += 1
            return None
        self._last_t = t
        self.tracked.update(d.id for d in dets)
        if update.steps == self._steps:
            return None
        self._steps = update.steps
        self.steps += 1
        at = {tr.id: tr.position for tr in self.core.get_session(self._session).tracks}
        now = {d.id for d in dets}  # (the shapes of tracks gone are forgotten)
        self._shapes = {i: s for i, s in self._shapes.items() if i in at or i in now}
        p = update.prediction
        return Output(stamp, self._predicted(stamp, p, at, msgtype == AUTOWARE),
                      self._markers(stamp, p, at), p)

    # -- PredictedObjects --------------------------------------------------------------------

    def _predicted(self, stamp: int, p: Prediction, at: dict[str, tuple[float, float]],
                   uuids: bool) -> bytes:
        """Per pedestrian: its modes (at most MAX_PATHS, most probable first; the most-likely
        future for a model without modes) as paths of 13 poses 0.4 s apart from its position
        at the step, each pose facing along the path, confidences summing to 1."""
        w = _Cdr()
        w.header(stamp, self.fixed)
        w.u32(len(p.agents))
        if not p.agents:
            return w.bytes()
        futures = np.array([[m.mean for m in a.modes[:MAX_PATHS]] or [a.mean]
                            for a in p.agents])  # (N, M, 12, 2)
        prob = np.array([[m.p for m in a.modes[:MAX_PATHS]] or [1.0] for a in p.agents])
        prob /= prob.sum(1, keepdims=True)  # (N, M)
        start = np.array([at[a.id] for a in p.agents])  # (N, 2)
        poses = _poses(futures.reshape(-1, *futures.shape[2:]), start.repeat(
            futures.shape[1], 0)).reshape(*futures.shape[:2], -1, 7)  # (N, M, 13, 7)
        for a, paths, conf, (x0, y0) in zip(p.agents, poses, prob.tolist(), start.tolist(),
                                            strict=True):
            kind, dims, foot = self._shapes.get(a.id, (1, PERSON_M, ()))
            w.raw(_uuid(a.id, uuids))
            # existence_probability 1, one classification: a pedestrian, of probability 1
            w.pack(4, "<fIB3xf", 1.0, 1, PEDESTRIAN, 1.0)
            kinematics = np.zeros(127)  # the initial pose, twist, acceleration, covariances 0
            kinematics[:7] = paths[0, 0]  # (facing its first step)
            kinematics[43] = math.hypot(a.mean[0][0] - x0, a.mean[0][1] - y0) / DT  # along x
            w.f64(kinematics)
            w.u32(len(paths))
            for path, q in zip(paths, conf, strict=True):
                w.u32(len(path))
                w.f64(path)
                w.pack(4, "<iIf", 0, round(DT * 1e9), q)  # time_step 0.4 s, confidence
            w.pack(1, "<B3xI", kind, len(foot))  # (after a float32: aligned)
            for point in foot:
                w.pack(4, "<3f", *point)
            w.f64(np.asarray(dims, float))
        return w.bytes()

    # -- MarkerArray -------------------------------------------------------------------------

    def _markers(self, stamp: int, p: Prediction, at: dict[str, tuple[float, float]]) -> bytes:
        """A DELETEALL, then per pedestrian: its most-likely path (LINE_STRIP, ns "path"), its
        1-sigma ellipses at ELLIPSE_S (flat CYLINDERs, ns "ellipse"), and its attention (a
        LINE_LIST to its neighbours, each line as opaque as its weight, ns "attention")."""
        steps = [round(s / DT) - 1 for s in ELLIPSE_S]
        todo: list[tuple[Any, ...]] = [("", 0, 0, 3, _IDENT, (0.0,) * 3, (0.0,) * 4, (), ())]
        for k, a in enumerate(p.agents):
            x0, y0 = at[a.id]
            r, g, b = _colour(a.id)
            line = np.zeros((13, 3))
            line[0, :2], line[1:, :2] = (x0, y0), a.mean
            todo.append(("path", k, 4, 0, _IDENT, (0.05, 0.0, 0.0), (r, g, b, 1.0), line, ()))
            for j, s in enumerate(steps):
                major, minor, angle = ellipse(*a.sigma[s], a.rho[s])
                where = (*a.mean[s], 0.0, 0.0, 0.0, math.sin(angle / 2), math.cos(angle / 2))
                todo.append(("ellipse", len(steps) * k + j, 3, 0, where,
                             (2 * major, 2 * minor, 0.02), (r, g, b, 0.3), (), ()))
            ends = [(at[u], wt) for u, wt in a.attention.items() if u in at]
            if ends:
                pts = np.zeros((2 * len(ends), 3))
                pts[0::2, :2] = (x0, y0)
                pts[1::2, :2] = [e for e, _ in ends]
                colours = [(r, g, b, float(wt)) for _, wt in ends for _ in (0, 1)]
                todo.append(("attention", k, 5, 0, _IDENT, (0.03, 0.0, 0.0), (r, g, b, 1.0), pts,
                             colours))
        w = _Cdr()
        w.u32(len(todo))
        head = _Cdr.alone(lambda h: h.header(stamp, self.fixed))
        for ns, mid, kind, action, where, scale, rgba, points, colours in todo:
            w.pack(4, "")
            w.raw(head)  # (from a 4-aligned offset, 4-aligned at most: the same bytes)
            w.string(ns)
            w.pack(4, "<3i", mid, kind, action)  # (action: DELETEALL first, then ADD)
            w.pack(8, "<10d4f", *where, *scale, *rgba)
            w.pack(4, "<iIBxxxI", 0, 0, 0, len(points))  # lifetime 0: until the next
            if len(points):  # DELETEALL; frame_locked false
                w.f64(points)
            w.u32(len(colours))
            for c in colours:
                w.pack(4, "<4f", *c)
            w.pack(4, "")
            w.raw(_MARKER_TAIL)
        return w.bytes()


_IDENT = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)  # a pose: at the origin, unrotated


class _Cdr:
    """CDR, little-endian, as ROS 2 serializes a message: each number aligned to its size,
    counted from after the 4-byte encapsulation header."""

    def __init__(self) -> None:
        self.buf = bytearray(b"\x00\x01\x00\x00")

    def _align(self, n: int) -> None:
        self.buf += b"\x00" * (-(len(self.buf) - 4) % n)

    @staticmethod
    def alone(fill: Callable[[_Cdr], None]) -> bytes:
        """What `fill` writes from an 8-aligned offset: the same bytes from any offset aligned
        to the largest number it writes."""
        w = _Cdr()
        fill(w)
        return bytes(w.buf[4:])

    def raw(self, data: bytes) -> None:
        self.buf += data

    def pack(self, align: int, fmt: str, *values: Any) -> None:
        """values by struct's fmt (its own padding within), aligned to `align` first."""
        self._align(align)
        self.buf += struct.pack(fmt, *values)

    def u32(self, v: int) -> None:
        self._align(4)
        self.buf += struct.pack("<I", v)

    def f64(self, a: np.ndarray) -> None:
        self._align(8)
        self.buf += np.ascontiguousarray(a, "<f8").tobytes()

    def string(self, s: str) -> None:
        b = s.encode() + b"\x00"
        self.u32(len(b))
        self.buf += b

    def header(self, ns: int, frame: str) -> None:
        self.pack(4, "<iI", ns // 1_000_000_000, ns % 1_000_000_000)
        self.string(frame)

    def bytes(self) -> bytes:
        return bytes(self.buf)


def _tail(w: _Cdr) -> None:
    """A Marker's fields after its colours, all empty: texture_resource, texture (a
    CompressedImage), uv_coordinates, text, mesh_resource, mesh_file, mesh_use_embedded_..."""
    w.string("")
    w.header(0, "")
    w.string("")
    w.u32(0)
    w.u32(0)
    w.string("")
    w.string("")
    w.string("")
    w.u32(0)
    w.buf.append(0)


_MARKER_TAIL = _Cdr.alone(_tail)  # (no number wider than 4 bytes: the same from any 4-aligned)


def _poses(futures: np.ndarray, start: np.ndarray) -> np.ndarray:
    """Futures (M, 12, 2) metres from `start` (M, 2) as poses (M, 13, 7): x, y, z, then the
    quaternion of each point's heading (along the path to it; the first: along the first
    step)."""
    m, s = futures.shape[:2]
    out = np.zeros((m, s + 1, 7))
    out[:, 0, :2], out[:, 1:, :2] = start, futures
    d = np.diff(out[:, :, :2], axis=1)  # (M, 12, 2)
    yaw = np.arctan2(d[..., 1], d[..., 0])
    yaw = np.concatenate([yaw[:, :1], yaw], 1)  # (M, 13)
    out[..., 5], out[..., 6] = np.sin(yaw / 2), np.cos(yaw / 2)
    return out


def ellipse(sx: float, sy: float, rho: float) -> tuple[float, float, float]:
    """The 1-sigma ellipse of a Gaussian of sigmas sx, sy (m) and correlation rho: its semi-axes
    (m, major first) and the major axis' angle (radians from x)."""
    c = rho * sx * sy
    half, mid = (sx * sx - sy * sy) / 2, (sx * sx + sy * sy) / 2
    d = math.hypot(half, c)
    return math.sqrt(mid + d), math.sqrt(max(mid - d, 0.0)), 0.5 * math.atan2(2 * c, 2 * half)


def _uuid(track: str, is_uuid: bool) -> bytes:
    return bytes.fromhex(track) if is_uuid else uuid.uuid5(ID_SPACE, track).bytes


def _colour(track: str) -> tuple[float, float, float]:
    return colorsys.hsv_to_rgb((zlib.crc32(track.encode()) % 360) / 360, 0.75, 0.95)
