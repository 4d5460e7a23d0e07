"""sattn replay: a real ETH/UCY scene as a robot's bag (detections in a sensor frame on a moving
robot, with its /tf), replayed, read back and checked against a real server's REST windows."""

from __future__ import annotations

import math
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("rosbags")

from rosbags.highlevel import AnyReader  # noqa: E402
from sattn.model.checkpoint import default_checkpoint  # noqa: E402
from sattn.model.data import load_split  # noqa: E402
from sattn.service.engine import Engine  # noqa: E402
from sattn_client.convert_json import prediction_from_json  # noqa: E402

from sattn.cli import main  # noqa: E402
from sattn.ros import (  # noqa: E402
    AUTOWARE,
    ELLIPSE_S,
    MARKERS,
    PEOPLE,
    PREDICTED,
    TF,
    VISION,
    TfBuffer,
    UnknownFrame,
    ellipse,
    typestore,
)
from sattn.ros_bag import OUT_TOPICS, write_bag  # noqa: E402
from tests.service.conftest import Running, settings  # noqa: E402

STORE = typestore()
T = STORE.types
T0 = 1_700_000_000 * 10**9  # ns: the bag's first detection
STEPS = 14  # grid steps of the scene replayed (0.4 s each), at 10 Hz
SENSOR = (0.2, -0.1, 0.3)  # laser in base_link: x, y (m), yaw
UUIDS: dict[str, bytes] = {}


def robot(t_s: np.ndarray) -> np.ndarray:
    """base_link in odom (x, y, yaw) at t_s seconds after T0: a curve, turning."""
    return np.stack([3.0 + 0.8 * t_s, -2.0 + 0.5 * np.sin(t_s), 1.0 + 0.3 * t_s], -1)


TF_NS = np.arange(T0 - 500_000_000 + 13_000_000, T0 + (STEPS * 4 + 8) * 100_000_000, 50_000_000)


def robot_at(ns: int) -> np.ndarray:
    """The robot's pose between the /tf samples, linear as the replay takes it."""
    s = (TF_NS - T0) * 1e-9
    pose = robot(s)
    return np.array([np.interp((ns - T0) * 1e-9, s, pose[:, i]) for i in range(3)])


def to_local(xy: np.ndarray, pose: np.ndarray | tuple[float, ...]) -> np.ndarray:
    """Points of the parent frame in a child frame at `pose` (x, y, yaw) in it."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    d = xy - np.asarray(pose[:2])
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], -1)


def stamp(ns: int) -> Any:
    return T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)


def header(ns: int, frame: str) -> Any:
    return T["std_msgs/msg/Header"](stamp=stamp(ns), frame_id=frame)


def point(x: float, y: float, z: float = 0.0) -> Any:
    return T["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=z)


def quat(yaw: float) -> Any:
    return T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2),
                                             w=math.cos(yaw / 2))


def pose(x: float, y: float, yaw: float = 0.0) -> Any:
    return T["geometry_msgs/msg/Pose"](position=point(x, y, 0.9), orientation=quat(yaw))


def v3(x: float, y: float, z: float) -> Any:
    return T["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)


def transform(ns: int, parent: str, child: str, p: np.ndarray | tuple[float, ...]) -> Any:
    return T["geometry_msgs/msg/TransformStamped"](
        header=header(ns, parent), child_frame_id=child, transform=T[
            "geometry_msgs/msg/Transform"](translation=v3(float(p[0]), float(p[1]), 0.3),
                                           rotation=quat(float(p[2]))))


def covariance(kind: str) -> Any:
    return T[f"geometry_msgs/msg/{kind}WithCovariance"](
        **{kind.lower(): T[f"geometry_msgs/msg/{kind}"](linear=v3(0, 0, 0), angular=v3(0, 0, 0))},
        covariance=np.zeros(36))


def message(msgtype: str, ns: int, frame: str, people: list[tuple[str, float, float]]) -> Any:
    """An input message of msgtype with these people (id, x, y) in `frame`."""
    h = header(ns, frame)
    if msgtype == VISION:
        return T[VISION](header=h, detections=[T["vision_msgs/msg/Detection3D"](
            header=h, results=[], bbox=T["vision_msgs/msg/BoundingBox3D"](
                center=pose(x, y), size=v3(0.5, 0.4, 1.8)), id=i) for i, x, y in people])
    if msgtype == PEOPLE:
        return T[PEOPLE](header=h, people=[T["people_msgs/msg/Person"](
            name=i, position=point(x, y), velocity=point(0, 0), reliability=1.0, tagnames=[],
            tags=[]) for i, x, y in people])
    cls = T["autoware_perception_msgs/msg/ObjectClassification"]

    def obj(i: str, x: float, y: float, label: int) -> Any:
        return T["autoware_perception_msgs/msg/TrackedObject"](
            object_id=T["unique_identifier_msgs/msg/UUID"](
                uuid=np.frombuffer(UUIDS.setdefault(i, np.random.default_rng(len(UUIDS))
                                                    .bytes(16)), np.uint8).copy()),
            existence_probability=1.0,
            classification=[cls(label=label, probability=0.9), cls(label=0, probability=0.1)],
            kinematics=T["autoware_perception_msgs/msg/TrackedObjectKinematics"](
                pose_with_covariance=T["geometry_msgs/msg/PoseWithCovariance"](
                    pose=pose(x, y), covariance=np.zeros(36)),
                twist_with_covariance=covariance("Twist"),
                acceleration_with_covariance=covariance("Accel"), orientation_availability=0,
                is_stationary=False),
            shape=T["autoware_perception_msgs/msg/Shape"](
                type=1, footprint=T["geometry_msgs/msg/Polygon"](points=[]),
                dimensions=v3(0.6, 0.6, 1.7)))

    car = obj("car", 1.0, 1.0, 1)  # (not a pedestrian: left out)
    return T[AUTOWARE](header=h, objects=[car, *(obj(i, x, y, 7) for i, x, y in people)])


def scene_frames() -> list[tuple[int, dict[str, np.ndarray]]]:
    """zara1's test scene, its first STEPS steps at 10 Hz: (stamp ns, id -> odom x, y) with
    each pedestrian linearly interpolated between its 0.4 s annotations."""
    (sc,) = load_split("zara1", "test")[:1]
    pos, here = sc.positions[:STEPS], sc.present[:STEPS]
    out = []
    for k in range(4 * (STEPS - 1) + 1):
        i, w = divmod(k, 4)
        j = min(i + 1, STEPS - 1)
        both = here[i] & (here[j] if w else here[i])
        xy = pos[i] + (w / 4) * (pos[j] - pos[i])
        out.append((T0 + k * 100_000_000,
                    {str(int(sc.ped_ids[p])): xy[p] for p in np.flatnonzero(both)}))
    return out


def scene_bag(path: Path, storage: str, msgtype: str, frames: Any = None,
              frame: str = "laser") -> None:
    """The scene's frames as `msgtype` in the laser frame of a moving robot, with /tf."""
    frames = scene_frames() if frames is None else frames
    msgs: list[tuple[str, int, Any]] = [("/tf_static", T0 - 10**9, T[TF](
        transforms=[transform(T0 - 10**9, "base_link", "laser", SENSOR)]))]
    msgs += [("/tf", int(ns), T[TF](transforms=[transform(int(ns), "odom", "base_link", p)]))
             for ns, p in zip(TF_NS, robot((TF_NS - T0) * 1e-9), strict=True)]
    for ns, people in frames:
        ids = list(people)
        world = np.array([people[i] for i in ids]).reshape(-1, 2)
        local = to_local(to_local(world, robot_at(ns)), SENSOR)
        msgs.append(("/tracks", ns + 30_000_000, message(
            msgtype, ns, frame, [(i, x, y) for i, (x, y) in zip(ids, local, strict=True)])))
    msgs.sort(key=lambda m: m[1])
    write_bag(path, storage, {"/tf_static": TF, "/tf": TF, "/tracks": msgtype}, msgs, STORE)


def read(bag: Path) -> dict[str, list[tuple[int, Any]]]:
    """topic -> (log time ns, message), each message as rosbags reads it (with the bag's own
    definitions), and serialized again by rosbags into the very bytes the bag holds."""
    out: dict[str, list[tuple[int, Any]]] = {}
    with AnyReader([bag]) as r:
        for c, ns, raw in r.messages():
            msg = r.deserialize(raw, c.msgtype)
            assert bytes(STORE.serialize_cdr(msg, c.msgtype)) == bytes(raw)
            out.setdefault(c.topic, []).append((ns, msg))
    return out


@pytest.fixture(scope="module")
def server() -> Iterator[Running]:
    engine = Engine.load(default_checkpoint("all"), "cpu")
    r = Running(settings(), engine)
    yield r
    r.close()


def table(printed: str) -> dict[str, str]:
    """The replay's summary table, row name -> value."""
    rows = [line.split("  ", 1) for line in printed.splitlines() if "  " in line]
    return {k.strip(): v.strip() for k, v in rows}


def xy(p: Any) -> tuple[float, float]:
    return p.x, p.y


def ns_of(h: Any) -> int:
    return h.stamp.sec * 10**9 + h.stamp.nanosec


@pytest.mark.parametrize("storage,msgtype", [("sqlite3", VISION), ("mcap", AUTOWARE),
                                             ("mcap", PEOPLE)])
def test_a_robots_bag_replays_into_the_rest_windows_predictions(
        tmp_path, server, capsys, storage, msgtype):
    frames = scene_frames()
    scene_bag(tmp_path / "in", storage, msgtype, frames)
    assert main(["replay", str(tmp_path / "in"), str(tmp_path / "out"), "--quiet"]) == 0
    summary = table(capsys.readouterr().out)
    assert summary["messages read"] == str(len(frames))
    assert summary["steps predicted"] == str(STEPS)
    assert int(summary["people tracked"]) == len(set().union(*(p for _, p in frames)))
    if msgtype == AUTOWARE:  # (the car of every message)
        assert summary["skipped detections: not a pedestrian"] == str(len(frames))
    out = read(tmp_path / "out")
    assert list((tmp_path / "out").glob("*.db3" if storage == "sqlite3" else "*.mcap"))
    with AnyReader([tmp_path / "out"]) as r:
        assert {t: i.msgtype for t, i in r.topics.items()} == {
            OUT_TOPICS["predicted"]: PREDICTED, OUT_TOPICS["markers"]: MARKERS}
    objects, markers = out[OUT_TOPICS["predicted"]], out[OUT_TOPICS["markers"]]
    assert len(objects) == len(markers) == STEPS  # one per 0.4 s step
    grid = [ns for ns, _ in frames[::4]]
    seen: dict[str, list[tuple[float, float] | None]] = {}
    compared = 0
    for k, ((log_ns, po), (_, ma)) in enumerate(zip(objects, markers, strict=True)):
        # stamped with the detections that completed the step, written in the fixed frame
        assert ns_of(po.header) == grid[k] and po.header.frame_id == "odom"
        assert log_ns == grid[k] + 30_000_000
        now = frames[4 * k][1]
        for i in set(seen) | set(now):
            seen.setdefault(i, [None] * k).append(
                tuple(now[i]) if i in now else None)  # type: ignore[arg-type]
        for track in seen.values():
            track += [None] * (k + 1 - len(track))
        prediction = _check_markers(ma, po, grid[k])
        for o in po.objects:
            paths = o.kinematics.predicted_paths
            assert len(paths) == 10 and all(len(pp.path) == 13 for pp in paths)
            assert sum(pp.confidence for pp in paths) == pytest.approx(1.0, abs=1e-5)
            assert all(pp.time_step.sec == 0 and pp.time_step.nanosec == 400_000_000
                       for pp in paths)
        if k != 7:
            continue  # (a session equals a window fed the same 8 steps: its eighth)
        assert all(v[-1] is not None for v in seen.values())  # (nobody coasting)
        window = {"agents": [{"id": i, "positions": [list(p) if p else None for p in v[-8:]]}
                             for i, v in seen.items()], "modes": 20}
        r = server.http.post("/v1/predict", json=window)
        assert r.status_code == 200, r.text
        rest = prediction_from_json(r.json())
        ids = _ids(po, msgtype)
        assert sorted(ids) == sorted(rest.ids)
        for o, i in zip(po.objects, ids, strict=True):
            a = rest.agent(i)
            paths = o.kinematics.predicted_paths
            top = [m.p for m in a.modes[:10]]
            np.testing.assert_allclose([pp.confidence for pp in paths],
                                       np.array(top) / sum(top), atol=1e-6)
            for pp, m in zip(paths, a.modes, strict=False):
                got = np.array([xy(q.position) for q in pp.path])
                np.testing.assert_allclose(got[0], seen[i][-1], atol=1e-5)
                np.testing.assert_allclose(got[1:], m.mean, atol=1e-5)
            np.testing.assert_allclose(prediction[i]["mean"], a.mean, atol=1e-5)
            for s_k, (mean, major, minor, angle) in prediction[i]["ellipses"].items():
                np.testing.assert_allclose(mean, a.mean[s_k], atol=1e-5)
                want = ellipse(*a.sigma[s_k], a.rho[s_k])
                np.testing.assert_allclose((major, minor), want[:2], atol=1e-5)
                if want[0] - want[1] > 1e-3:  # (a circle has no axis)
                    assert math.sin(angle - want[2]) == pytest.approx(0.0, abs=1e-4)
            assert prediction[i]["attention"] == pytest.approx(dict(a.attention), abs=1e-5)
        compared += 1
    assert compared == 1


def _ids(po: Any, msgtype: str) -> list[str]:
    """The track ids of the objects: the UUIDs of autoware's, else those made from the ids."""
    import uuid

    from sattn.ros import ID_SPACE

    raw = [bytes(bytearray(o.object_id.uuid)) for o in po.objects]
    if msgtype == AUTOWARE:
        by = {v: k for k, v in UUIDS.items()}
        return [by[b] for b in raw]
    names = {uuid.uuid5(ID_SPACE, str(i)).bytes: str(i) for i in range(1000)}
    return [names[b] for b in raw]


def _check_markers(ma: Any, po: Any, ns: int) -> dict[str, dict[str, Any]]:
    """The markers are well-formed; per pedestrian (by the order of po's objects) its path,
    ellipses (step -> mean, semi-axes, angle) and attention (neighbour -> weight) as drawn."""
    m = ma.markers
    assert m[0].action == 3  # DELETEALL first
    for x in m[1:]:
        assert x.action == 0 and x.header.frame_id == "odom" and ns_of(x.header) == ns
        assert 0 <= x.color.a <= 1
    keys = [(x.ns, x.id) for x in m[1:]]
    assert len(keys) == len(set(keys))
    paths = [x for x in m if x.ns == "path"]
    ellipses = [x for x in m if x.ns == "ellipse"]
    lines = {x.id: x for x in m if x.ns == "attention"}
    assert len(paths) == len(po.objects) and len(ellipses) == 3 * len(po.objects)
    starts = {xy(x.points[0]): k for k, x in enumerate(paths)}
    out = {}
    for k, (path, o) in enumerate(zip(paths, po.objects, strict=True)):
        assert path.type == 4 and len(path.points) == 13 and path.scale.x > 0
        first = o.kinematics.predicted_paths[0].path[0].position
        assert xy(path.points[0]) == xy(first)
        drawn = {}
        for e in ellipses[3 * k:3 * k + 3]:
            assert e.type == 3 and e.scale.z > 0 and e.scale.x >= e.scale.y > 0
            q = e.pose.orientation
            assert q.x == q.y == 0 and q.z ** 2 + q.w ** 2 == pytest.approx(1)
            drawn[len(drawn)] = (xy(e.pose.position), e.scale.x / 2, e.scale.y / 2,
                                 2 * math.atan2(q.z, q.w))
        steps = [round(s / 0.4) - 1 for s in ELLIPSE_S]
        weights = {}
        if k in lines:
            a = lines[k]
            assert a.type == 5 and len(a.points) % 2 == 0 and len(a.colors) == len(a.points)
            for j in range(0, len(a.points), 2):
                assert xy(a.points[j]) == xy(path.points[0])
                weights[starts[xy(a.points[j + 1])]] = a.colors[j].a
        out[k] = {"mean": [xy(p) for p in path.points[1:]],
                  "ellipses": {steps[j]: v for j, v in drawn.items()}, "weights": weights}
    return _by_id(out, po)


def _by_id(out: dict[int, dict[str, Any]], po: Any) -> dict[str, dict[str, Any]]:
    ids = _ids(po, AUTOWARE if po.objects and bytes(bytearray(
        po.objects[0].object_id.uuid)) in set(UUIDS.values()) else VISION)
    return {ids[k]: {**v, "attention": {ids[j]: w for j, w in v["weights"].items()}}
            for k, v in out.items()}


def test_tf_lookups_interpolate_compose_invert_and_never_extrapolate():
    tf = TfBuffer()
    tf.add(T[TF](transforms=[transform(T0, "odom", "base_link", (1.0, 2.0, 3.1)),
                             transform(T0 + 10**9, "odom", "base_link", (3.0, 2.0, -3.1))]))
    tf.add(T[TF](transforms=[transform(0, "base_link", "laser", SENSOR)]), static=True)
    mid = T0 + 250_000_000
    robot_mid = (1.5, 2.0, 3.1 + 0.25 * (2 * math.pi - 6.2))  # (yaw the short way, past pi)
    world = np.array([[1.0, 1.0], [-2.0, 3.0], [7.0, -4.0]])
    local = to_local(to_local(world, robot_mid), SENSOR)
    for target, source, a, b in (("odom", "laser", local, world), ("laser", "odom", world, local),
                                 ("base_link", "odom", world, to_local(world, robot_mid))):
        found = tf.lookup(target, source, mid)
        assert found is not None
        x, y, yaw = found
        c, s = math.cos(yaw), math.sin(yaw)
        got = np.stack([x + c * a[:, 0] - s * a[:, 1], y + s * a[:, 0] + c * a[:, 1]], -1)
        np.testing.assert_allclose(got, b, atol=1e-9)
    assert tf.lookup("laser", "laser", mid) == (0.0, 0.0, 0.0)
    for late in (T0 - 1, T0 + 10**9 + 1):  # outside the transforms: not known
        assert tf.lookup("odom", "laser", late) is None
    static = tf.lookup("base_link", "laser", T0 - 10**12)  # (a static link: at any stamp)
    assert static is not None
    np.testing.assert_allclose(static, SENSOR, atol=1e-12)
    with pytest.raises(UnknownFrame, match="'camera' is not connected"):
        tf.lookup("odom", "camera", mid)


def test_a_bag_without_tracked_people_lists_its_topics(tmp_path, capsys):
    write_bag(tmp_path / "in", "sqlite3", {"/tf": TF, "/chatter": "std_msgs/msg/String"},
              [("/chatter", T0, T["std_msgs/msg/String"](data="hi"))], STORE)
    assert main(["replay", str(tmp_path / "in"), str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "no topic of tracked people" in err
    assert "/chatter (std_msgs/msg/String)" in err and "/tf (tf2_msgs/msg/TFMessage)" in err
    assert VISION in err and not (tmp_path / "out").exists()


def test_the_topic_to_replay_is_named_when_there_are_several(tmp_path, capsys):
    frames = scene_frames()[:9]
    msgs = [("/a", ns, message(PEOPLE, ns, "odom", [("1", 1.0, 2.0)])) for ns, _ in frames]
    msgs += [("/b", ns + 1, message(VISION, ns, "odom", [("1", 1.0, 2.0)])) for ns, _ in frames]
    write_bag(tmp_path / "in", "mcap", {"/a": PEOPLE, "/b": VISION}, msgs, STORE)
    assert main(["replay", str(tmp_path / "in"), str(tmp_path / "out"), "--quiet"]) == 2
    assert "several topics of tracked people (/a, /b): pick one with --topic" in (
        capsys.readouterr().err)
    assert main(["replay", str(tmp_path / "in"), str(tmp_path / "out"), "--topic", "/c"]) == 2
    assert "--topic /c is not in it" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
    assert main(["replay", str(tmp_path / "in"), str(tmp_path / "out"), "--topic", "/b",
                 "--quiet"]) == 0  # (in the fixed frame itself: no /tf needed)
    summary = table(capsys.readouterr().out)
    assert summary["input"] == f"/b ({VISION})" and summary["steps predicted"] == "3"


def test_realtime_paces_the_replay_by_the_bags_times(tmp_path, monkeypatch, capsys):
    import time

    import sattn.ros_bag

    due: list[float] = []  # when each message was due
    sleep = time.sleep
    monkeypatch.setattr(sattn.ros_bag.time, "sleep",
                        lambda s: due.append(time.monotonic() + s) or sleep(s))
    scene_bag(tmp_path / "in", "sqlite3", VISION, scene_frames()[:11])  # 1 s of detections
    assert main(["replay", str(tmp_path / "in"), str(tmp_path / "out"), "--realtime",
                 "--quiet"]) == 0
    assert len(due) == 11 and due == sorted(due)
    assert due[-1] - due[0] == pytest.approx(1.0, abs=0.05)


def test_an_unknown_frame_is_refused_and_no_bag_is_written(tmp_path, capsys):
    scene_bag(tmp_path / "in", "mcap", VISION, scene_frames()[:6], frame="camera")
    assert main(["replay", str(tmp_path / "in"), str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "'camera' is not connected to the fixed frame 'odom'" in err
    assert "base_link, laser, odom" in err
    assert not (tmp_path / "out").exists() and list(tmp_path.iterdir()) == [tmp_path / "in"]


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_a_truncated_bag_is_refused_and_no_bag_is_written(tmp_path, capsys, storage):
    scene_bag(tmp_path / "in", storage, VISION)
    (data,) = [p for p in (tmp_path / "in").iterdir() if p.suffix in (".db3", ".mcap")]
    raw = data.read_bytes()
    data.write_bytes(raw[:len(raw) // 2])
    assert main(["replay", str(tmp_path / "in"), str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "cannot be read, truncated or damaged?" in err and str(tmp_path / "in") in err
    assert list(tmp_path.iterdir()) == [tmp_path / "in"]


def test_nan_positions_and_detections_without_a_transform_are_skipped_and_counted(
        tmp_path, capsys):
    frames = scene_frames()
    bad = [(ns, {**people, "ghost": np.array([math.nan, 1.0])}) for ns, people in frames]
    late = int(TF_NS[-1]) + 500_000_000  # after the last /tf: its transform is not known
    bad.append((late, {"9": np.array([1.0, 2.0]), "10": np.array([2.0, 2.0])}))
    scene_bag(tmp_path / "in", "sqlite3", PEOPLE, bad)
    assert main(["replay", str(tmp_path / "in"), str(tmp_path / "out")]) == 0
    summary = table(capsys.readouterr().out)
    assert summary["skipped detections: position not finite (NaN or inf)"] == str(len(frames))
    assert summary["skipped detections: no transform to the fixed frame at its stamp"] == "2"
    assert summary["steps predicted"] == str(STEPS)
    out = read(tmp_path / "out")
    assert len(out[OUT_TOPICS["predicted"]]) == STEPS
    shutil.rmtree(tmp_path / "out")


def test_replay_without_rosbags_says_what_to_install(monkeypatch, capsys):
    import builtins
    import sys

    real = builtins.__import__

    def no_rosbags(name: str, *a: Any, **kw: Any) -> Any:
        if name.startswith("rosbags"):
            raise ModuleNotFoundError(f"No module named {name!r}", name="rosbags")
        return real(name, *a, **kw)

    monkeypatch.setattr(builtins, "__import__", no_rosbags)
    for mod in [m for m in sys.modules if m.startswith(("sattn.ros", "rosbags"))]:
        monkeypatch.delitem(sys.modules, mod)
    with pytest.raises(SystemExit) as e:
        main(["replay", "a", "b"])
    assert "pip install 'sattn[ros]'" in str(e.value)



def test_the_pages_links_lead_somewhere():
    import re

    page = Path(__file__).resolve().parents[1] / "docs" / "ros.md"
    links = re.findall(r"\]\(([^)#\s]+)", page.read_text())
    local = [link for link in links if not link.startswith(("http://", "https://"))]
    assert local and [link for link in local if not (page.parent / link).exists()] == []
