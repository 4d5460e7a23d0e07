"""`sattn replay IN_BAG OUT_BAG`: a rosbag2 of tracked people (sqlite3 or MCAP) through a sattn
session at the bag's own times, into a bag of its predictions (sattn.ros does the messages).

The output is written beside OUT_BAG and moved there once complete: a replay that fails (a bag it
cannot read, a frame /tf does not know) leaves no OUT_BAG behind.
"""

from __future__ import annotations

import shutil
import tempfile
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys.store import Typestore
from tqdm import tqdm

from sattn.ros import INPUTS, MARKERS, MAX_PATHS, PREDICTED, TF, Converter, typestore

__all__ = ["OUT_TOPICS", "BagError", "Summary", "replay", "write_bag"]

OUT_TOPICS = {"predicted": "/sattn/predicted_objects", "markers": "/sattn/markers"}
TF_TOPICS = {"/tf": False, "/tf_static": True}  # topic -> static


class BagError(ValueError):
    """A bag that cannot be read, or holds nothing to replay."""


@dataclass(frozen=True)
class Summary:
    """What a replay did: messages read, people tracked, steps predicted, and what it left out."""

    topic: str
    msgtype: str
    messages: int
    people: int
    steps: int
    skipped: dict[str, int]  # detections, by why
    refused: dict[str, int]  # whole messages, by why
    seconds: float
    out: str

    def table(self) -> str:
        rows = [("input", f"{self.topic} ({self.msgtype})"), ("messages read", self.messages),
                ("people tracked", self.people), ("steps predicted", self.steps),
                *((f"skipped detections: {k}", v) for k, v in sorted(self.skipped.items())),
                *((f"refused messages: {k}", v) for k, v in sorted(self.refused.items())),
                ("seconds", f"{self.seconds:.1f}"), ("written", self.out)]
        width = max(len(k) for k, _ in rows)
        return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


def _storage(bag: Path) -> str:
    return "mcap" if any(bag.glob("*.mcap")) else "sqlite3"


def _damaged(bag: Path, err: BaseException) -> BagError:
    return BagError(f"{bag} cannot be read, truncated or damaged? ({type(err).__name__}: {err})")


def _messages(reader: AnyReader, conns: list[Any], bag: Path) -> Iterator[tuple[Any, int, Any]]:
    """(connection, log time ns, message), every read error a BagError."""
    try:
        for conn, ns, raw in reader.messages(connections=conns):
            yield conn, ns, reader.deserialize(raw, conn.msgtype)
    except BagError:
        raise
    except Exception as err:  # (sqlite3, MCAP and CDR errors alike: the bag is bad)
        raise _damaged(bag, err) from err


def replay(in_bag: str | Path, out_bag: str | Path, topic: str | None = None,
           fixed_frame: str = "odom", paths: int = MAX_PATHS, storage: str | None = None,
           realtime: bool = False, model: str | Path | None = None, device: str = "cpu",
           threads: int = 0, progress: bool = True,
           converter: Converter | None = None) -> Summary:
    """Replay in_bag's tracked people into out_bag (storage sqlite3 or mcap, default in_bag's);
    realtime: paced by the bag's log times, else as fast as it computes. converter: one made
    already (its session fresh), instead of one over `model`."""
    src, dst = Path(in_bag), Path(out_bag)
    if not src.exists():
        raise FileNotFoundError(f"{src}: no such bag")
    if dst.exists():
        raise BagError(f"{dst} exists already: name a new OUT_BAG")
    if not 1 <= paths <= MAX_PATHS:
        raise ValueError(f"--paths must be 1 to {MAX_PATHS}, not {paths}")
    store = typestore()
    started = time.perf_counter()
    try:
        reader = AnyReader([src], default_typestore=store)
        reader.open()
    except Exception as err:
        raise _damaged(src, err) from err
    try:
        conn = _input(reader, topic, src)
        tf = [c for c in reader.connections if c.topic in TF_TOPICS and c.msgtype == TF]
        conv = converter or Converter.load(model, device, threads, fixed_frame=fixed_frame,
                                           paths=paths)
        try:
            for c, _, msg in _messages(reader, tf, src) if tf else ():
                conv.on_tf(msg, TF_TOPICS[c.topic])
            total = reader.topics[conn.topic].msgcount
            messages = _write(reader, conn, conv, src, dst, storage or _storage(src), store,
                              realtime, tqdm(total=total, unit="msg", disable=not progress,
                                             desc="replay"))
        finally:
            if converter is None:
                conv.close()
    finally:
        reader.close()
    return Summary(conn.topic, conn.msgtype, messages, len(conv.tracked), conv.steps,
                   dict(conv.skipped), dict(conv.refused), time.perf_counter() - started,
                   str(dst))


def _input(reader: AnyReader, topic: str | None, bag: Path) -> Any:
    """The connection of the topic to replay: `topic`, or the bag's one of an input type."""
    found = {c.topic: c for c in reader.connections if c.msgtype in INPUTS}
    if topic is not None and topic not in found:
        why = "is not in it" if topic not in reader.topics else "is of a type not replayed"
        raise BagError(f"--topic {topic} {why}; {_listing(reader)}")
    if topic is None and len(found) != 1:
        if not found:
            raise BagError(f"{bag} has no topic of tracked people; {_listing(reader)}")
        raise BagError(f"{bag} has several topics of tracked people ({', '.join(sorted(found))})"
                       ": pick one with --topic")
    return found[topic if topic is not None else next(iter(found))]


def _listing(reader: AnyReader) -> str:
    have = ", ".join(f"{t} ({i.msgtype})" for t, i in sorted(reader.topics.items())) or "none"
    return f"its topics: {have}; replayed types: {', '.join(INPUTS)}"


def _write(reader: AnyReader, conn: Any, conv: Converter, src: Path, dst: Path, storage: str,
           store: Typestore, realtime: bool, bar: Any) -> int:
    """Every message of conn through conv, its outputs into dst (moved there once complete)."""
    tmp = Path(tempfile.mkdtemp(prefix=f".{dst.name}.", dir=dst.parent))
    messages, wall0, log0 = 0, 0.0, None
    try:
        with Writer(tmp / dst.name, version=9, storage_plugin=StoragePlugin[storage.upper()]
                    ) as w:
            out_p = w.add_connection(OUT_TOPICS["predicted"], PREDICTED, typestore=store)
            out_m = w.add_connection(OUT_TOPICS["markers"], MARKERS, typestore=store)
            with bar:
                for _, ns, msg in _messages(reader, [conn], src):
                    if realtime:
                        if log0 is None:
                            log0, wall0 = ns, time.monotonic()
                        time.sleep(max(0.0, wall0 + (ns - log0) * 1e-9 - time.monotonic()))
                    messages += 1
                    bar.update()
                    out = conv.on_message(conn.msgtype, msg)
                    if out is not None:
                        w.write(out_p, ns, out.predicted)
                        w.write(out_m, ns, out.markers)
        (tmp / dst.name).rename(dst)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return messages


def write_bag(path: str | Path, storage: str, topics: dict[str, str],
              messages: Iterable[tuple[str, int, Any]], store: Typestore | None = None) -> None:
    """A rosbag2 of `messages` (topic, log time ns, message) on `topics` (topic -> type)."""
    store = store or typestore()
    with Writer(Path(path), version=9, storage_plugin=StoragePlugin[storage.upper()]) as w:
        conns = {t: w.add_connection(t, m, typestore=store) for t, m in topics.items()}
        for t, ns, msg in messages:
            w.write(conns[t], ns, store.serialize_cdr(msg, topics[t]))
