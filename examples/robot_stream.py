"""A robot's loop: replay a real ETH/UCY scene as a 10 Hz detection stream through the SDK's
gRPC stream, and print, every 0.4 s step, the error of the predictions made 4.8 s earlier
against where the pedestrians then were.

    python examples/robot_stream.py --url grpc://localhost:50051 --scene zara1 --seconds 30

The annotations come at 2.5 Hz; the robot's detections are interpolated to 10 Hz with 3 cm of
noise. Needs only sattn-client and numpy (no torch). --data takes an ETH/UCY copy of either layout:
the standard one (`<fold>/test/*.txt`) or the compact one that the sattn package ships
(manifest.json naming gzip files), which is the default where sattn is installed.
"""

from __future__ import annotations

import argparse
import gzip
import importlib.resources
import io
import json
import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from sattn_client import Client, Detection, Frame, Prediction

STEP = 0.4  # seconds between annotated frames (every 10th video frame at 25 fps)


def default_data() -> str | None:
    """$SATTN_DATA, else the copy packaged in sattn, else None (sattn is not installed)."""
    if os.environ.get("SATTN_DATA"):
        return os.environ["SATTN_DATA"]
    try:
        return str(importlib.resources.files("sattn") / "data" / "eth_ucy")
    except ModuleNotFoundError:
        return None


def scene_text(root: Path, scene: str) -> str:
    """The text of the scene's test file, from a standard or a compact ETH/UCY copy."""
    if (root / "manifest.json").is_file():
        stored = json.loads((root / "manifest.json").read_text())["files"]
        (rel,) = sorted(r for r in stored if r.startswith(f"{scene}/test/"))
        return gzip.decompress((root / stored[rel]).read_bytes()).decode()
    (path,) = sorted((root / scene / "test").glob("*.txt"))
    return path.read_text()


def load_scene(root: Path, scene: str) -> dict[float, dict[str, tuple[float, float]]]:
    """{t seconds: {pedestrian id: (x, y) metres}} of the scene's test file."""
    rows = np.loadtxt(io.StringIO(scene_text(root, scene)))
    frames = np.unique(rows[:, 0])
    step = np.median(np.diff(frames))
    out: dict[float, dict[str, tuple[float, float]]] = {}
    for f, pid, x, y in rows:
        out.setdefault(round((f - frames[0]) / step * STEP, 6), {})[f"{int(pid)}"] = (x, y)
    return out


def detections_at_10hz(scene: dict[float, dict[str, tuple[float, float]]], start: float,
                       seconds: float, noise: float, seed: int) -> Iterator[Frame]:
    """Frames every 0.1 s: each pedestrian interpolated between its annotations, plus noise."""
    rng = np.random.default_rng(seed)
    times = sorted(scene)
    for k in range(int(seconds * 10)):
        t = start + 0.1 * k
        i = int(np.searchsorted(times, t, side="right")) - 1
        if i < 0 or i + 1 >= len(times):
            break
        t0, t1 = times[i], times[i + 1]
        w = (t - t0) / (t1 - t0)
        dets = []
        for pid, (x0, y0) in scene[t0].items():
            if pid in scene[t1]:
                x1, y1 = scene[t1][pid]
                x, y = x0 + w * (x1 - x0), y0 + w * (y1 - y0)
                dets.append(Detection(pid, x + rng.normal(0, noise), y + rng.normal(0, noise)))
        yield Frame(round(t, 6), tuple(dets))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--url", default="grpc://localhost:50051")
    p.add_argument("--data", default=default_data(),
                   help="ETH/UCY root (default $SATTN_DATA, else the copy packaged in sattn)")
    p.add_argument("--scene", default="zara1", choices=("eth", "hotel", "univ", "zara1", "zara2"))
    p.add_argument("--start", type=float, default=40.0, help="seconds into the scene")
    p.add_argument("--seconds", type=float, default=30.0)
    p.add_argument("--noise", type=float, default=0.03, help="metres")
    a = p.parse_args()
    if a.data is None:
        p.error("pass --data or set SATTN_DATA: sattn, which ships the data, is not installed")
    scene = load_scene(Path(a.data), a.scene)
    made: dict[float, Prediction] = {}  # step time -> the prediction made then
    last_step = -1
    print("   t (s)  peds  ADE 4.8 s ago (m)  FDE (m)  predicted")
    with Client(a.url) as c, c.session() as s:
        for u in s.stream(detections_at_10hz(scene, a.start, a.seconds, a.noise, seed=0)):
            if u.steps == last_step:
                continue  # a frame between grid steps: the same prediction
            last_step = u.steps
            now = u.prediction.t0
            made[round(now, 6)] = u.prediction
            old = made.pop(round(now - 12 * STEP, 6), None)
            if old is None:
                print(f"{now:8.1f}  {len(u.prediction.agents):4d}  (waiting 4.8 s for the truth)")
                continue
            ade, fde = [], []
            for ag in old.agents:  # compare with the annotations at the predicted times
                truth = [scene.get(_nearest(scene, t), {}).get(ag.id) for t in ag.t]
                if all(q is not None for q in truth):
                    d = np.linalg.norm(np.array(ag.mean) - np.array(truth), axis=1)
                    ade.append(d.mean())
                    fde.append(d[-1])
            if ade:
                print(f"{now:8.1f}  {len(u.prediction.agents):4d}  {np.mean(ade):17.2f}  "
                      f"{np.mean(fde):7.2f}  {len(ade)}")


def _nearest(scene: dict[float, dict[str, tuple[float, float]]], t: float) -> float:
    """The annotated time nearest t (the grid the stream's steps fall on)."""
    return round(round(t / STEP) * STEP, 6)


if __name__ == "__main__":
    main()
