"""`sattn demo`: a real ETH/UCY test scene replayed into a session at 10 Hz through the SDK, with
the live viewer to watch it.

Starts a server on free loopback ports with the viewer on (or uses the one at --url, which must
have SATTN_VIEWER=1 for the page), replays the scene's test file (annotations at 2.5 Hz,
interpolated to 10 Hz with 3 cm of noise, as examples/robot_stream.py does), asking for the 3
most probable modes, prints the viewer's URL, and runs until stopped (the scene loops).
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Iterator
from typing import Any

import httpx
import numpy as np
from sattn_client import Client, Detection, Frame

from sattn.model.data import FOLDS, load_split

__all__ = ["frames_at_10hz", "run_demo"]

NOISE_M = 0.03
MODES = 3


def frames_at_10hz(scene: str, seed: int = 0) -> Iterator[Frame]:
    """The scene's test file as 10 Hz frames (t from 0, seconds); every pedestrian linearly
    interpolated between its 0.4 s annotations, plus NOISE_M of noise."""
    (sc, *_) = load_split(scene, "test")
    rng = np.random.default_rng(seed)
    pos, here = sc.positions, sc.present
    for k in range(4 * (len(sc.frames) - 1)):
        i, w = divmod(k, 4)
        both = here[i] & here[i + 1]
        xy = pos[i] + (w / 4) * (pos[i + 1] - pos[i])
        dets = tuple(Detection(str(int(sc.ped_ids[p])), *(xy[p] + rng.normal(0, NOISE_M, 2)))
                     for p in np.flatnonzero(both))
        yield Frame(round(0.1 * k, 6), dets, 0, MODES)


def _local_server() -> tuple[str, str, Any]:
    """A server with the viewer on, on free loopback ports, in a daemon thread; its URLs and
    the Service (keep it: the servers go when it does)."""
    from sattn.service.load import Background
    from sattn.service.server import Service
    from sattn.service.settings import Settings

    settings = Settings.model_validate(dict(http_port=0, grpc_port=0, host="127.0.0.1",
                                            viewer=True, log_level="warning", session_ttl_s=60))
    service = Service(settings)
    asyncio.run_coroutine_threadsafe(service.start(), Background().loop).result(120)
    return (f"http://127.0.0.1:{service.http_port}", f"grpc://127.0.0.1:{service.grpc_port}",
            service)


def run_demo(scene: str, speed: float = 1.0, url: str | None = None,
             seconds: float = 0.0) -> None:
    """Replay `scene` (a fold name: its test file) at `speed` times real time, into url's
    server or a new one; seconds > 0 stops after that long (0: until interrupted)."""
    if scene not in FOLDS:
        raise ValueError(f"--scene: one of {', '.join(FOLDS)}, not {scene!r}")
    if speed <= 0:
        raise ValueError("--speed must be positive")
    if url is None:
        http, target, _server = _local_server()
    else:
        http = target = url.rstrip("/")
        with contextlib.suppress(httpx.TransportError):  # (nothing there: the client says so)
            if http.startswith("http") and httpx.get(f"{http}/view").status_code == 404:
                raise ValueError(f"{http} serves no viewer (its /view is 404): start that "
                                 "server with SATTN_VIEWER=1, or sattn serve --viewer")
    with Client(target) as c, c.session() as s:
        print(f"viewer: {http}/view/{s.session_id}", flush=True)
        start, sent = time.monotonic(), 0
        base = 0.0
        while True:
            last = 0.0
            for f in frames_at_10hz(scene, seed=sent):
                due = start + (base + f.t) / speed
                time.sleep(max(0.0, due - time.monotonic()))
                s.push(base + f.t, f.detections, modes=f.modes)
                sent += 1
                last = f.t
                if seconds and time.monotonic() - start >= seconds:
                    return
            base += last + 5.0  # the scene again, after a gap its tracks coast out in
