"""The `sattn` command: its --help names every subcommand, from the parser itself."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from collections.abc import Sequence
from typing import Any

from sattn.defaults import TrainArgs
from sattn.model.checkpoint import HEADS
from sattn.model.data import FOLDS
from sattn.model.network import ARCHS

TRAIN = TrainArgs(fold="", out="")  # the training flags' defaults
DATA_HELP = "ETH/UCY root, standard or compact (default $SATTN_DATA, else the packaged copy)"

__all__ = ["main"]


def _train(a: argparse.Namespace) -> int:
    from sattn.model.train import train

    model = {"head": a.head, **({"agent_frame": True} if a.agent_frame else {}),
             **(json.loads(a.model_config) if a.model_config else {})}
    args = TrainArgs(
        fold=a.fold, out=a.out or _run_path(a.fold, a.arch), arch=a.arch, epochs=a.epochs,
        stride=a.stride,
        batch=a.batch, lr=a.lr, lr_schedule=a.lr_schedule, decay_epochs=a.decay_epochs,
        clip=a.clip, seed=a.seed,
        bf16=a.bf16, augment=not a.no_augment, rollout=not a.teacher_forcing,
        all_steps=a.all_steps, ema=a.ema, ade_weight=a.ade_weight, paper=a.paper,
        val_stride=a.val_stride, max_windows=a.max_windows, data=a.data, threads=a.threads,
        weight_decay=a.weight_decay, speed_scale=a.speed_scale, init=a.init,
        model=model,
    )
    best = train(args, resume=a.resume)
    print(json.dumps({"checkpoint": args.out, "best_val": best}))
    return 0


def _run_path(fold: str, arch: str) -> str:
    return f"runs/{fold}.pt" if arch == "social-attention" else f"runs/{arch}/{fold}.pt"


def _evaluate(a: argparse.Namespace) -> int:
    from sattn.model.checkpoint import load_checkpoint
    from sattn.model.evaluate import evaluate_folds, parse_folds

    def own() -> str:  # the --model checkpoint's architecture
        return (load_checkpoint(a.model)["config"].get("arch", "social-attention") if a.model
                else "social-attention")

    archs = a.arch or [own()]
    if a.scenes:
        from sattn.model.evaluate import evaluate_scenes

        folds_only = [flag for flag, given in (
            ("--fold", a.fold != "all"), ("--split", a.split != "test"),
            ("--data", a.data is not None), ("--arch", a.arch is not None and a.arch != [own()]))
            if given]
        if folds_only:  # (the only checkpoints trained on every scene are Social Attention's)
            raise SystemExit(f"sattn evaluate: {', '.join(folds_only)} go with the folds, not "
                             "--scenes (which scores --model, default the served all.pt of "
                             "--head)")
        evaluate_scenes(a.scenes, a.model, a.protocol, a.samples, a.frame_s, a.seed, a.device,
                        a.json, a.stride, a.bf16, a.sampling, a.head)
        return 0
    if a.frame_s is not None:
        raise SystemExit("sattn evaluate: --frame-s goes with --scenes")
    evaluate_folds(parse_folds(a.fold), archs, a.protocol, a.samples, a.model, a.data, a.seed,
                   a.bf16, a.device, a.json, a.stride, a.sampling, a.split, a.head)
    return 0


def _data(a: argparse.Namespace) -> int:
    from sattn.model.download import check_layout, download

    if a.action == "download":
        download(a.dest, a.url)
    root = a.dest if a.action == "download" else a.data
    print(check_layout(root))
    return 0


def _bench(a: argparse.Namespace) -> int:
    from sattn.model.bench import run_bench

    run_bench(agents=a.agents, batches=a.batches, repeats=a.repeats, threads=a.threads,
              json_path=a.json, crowd=a.crowd, neighbours=a.neighbours, radius_m=a.radius,
              dense_max=a.dense_max, device=a.device)
    return 0


def _serve(a: argparse.Namespace) -> int:
    from sattn.service.server import serve
    from sattn.service.settings import settings_from_flags

    serve(settings_from_flags(a))
    return 0


def _bench_load(a: argparse.Namespace) -> int:
    from sattn.service.load import run_load

    run_load(sessions=a.sessions, agents=a.agents, seconds=a.seconds, rate_hz=a.rate,
             batching=a.batching, device=a.device, threads=a.threads, json_path=a.json,
             model=a.model, window_agents=a.window_agents, capacity=a.capacity,
             calls=a.calls, bf16=a.bf16)
    return 0


def _bench_soak(a: argparse.Namespace) -> int:
    from sattn.service.soak import run_soak

    out = run_soak(minutes=a.minutes, concurrency=a.concurrency, agents=a.agents,
                   every_s=a.every, json_path=a.json, threads=a.threads)
    return 0 if out["flat"] else 1


def _demo(a: argparse.Namespace) -> int:
    from sattn.demo import run_demo

    with contextlib.suppress(KeyboardInterrupt):
        run_demo(a.scene, a.speed, a.url, a.seconds)
    return 0


def _replay(a: argparse.Namespace) -> int:
    try:
        from sattn.ros_bag import replay
    except ModuleNotFoundError as err:
        if err.name != "rosbags":
            raise
        raise SystemExit("sattn replay: needs the rosbags library: pip install 'sattn[ros]'"
                         ) from err

    summary = replay(a.in_bag, a.out_bag, a.topic, a.fixed_frame, a.paths, a.storage,
                     a.realtime, a.model, a.device, a.threads, progress=not a.quiet)
    print(summary.table())
    return 0


class _Parser(argparse.ArgumentParser):
    """An argument parser whose --help states each flag's default, but that of a switch, of a
    flag without one, or of one whose help says it already."""

    def add_argument(self, *args: Any, **kwargs: Any) -> argparse.Action:
        action = super().add_argument(*args, **kwargs)
        d = action.default
        if action.option_strings and all(d is not x for x in (None, False, argparse.SUPPRESS)) and (
                "(default" not in (action.help or "")):
            shown = " ".join(map(str, d)) if isinstance(d, list) else str(d)
            action.help = f"{action.help} (default {shown})" if action.help else f"default {shown}"
        return action


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="sattn")
    sub = p.add_subparsers(dest="cmd", required=True)

    from sattn.service.settings import add_settings_flags

    sv = sub.add_parser("serve", help="serve predictions over REST and gRPC (settings: SATTN_*)")
    add_settings_flags(sv)
    sv.set_defaults(fn=_serve)

    dm = sub.add_parser("demo", help="replay a real scene into a session at 10 Hz and print "
                        "the live viewer's URL")
    dm.add_argument("--scene", choices=FOLDS, default="zara1")
    dm.add_argument("--speed", type=float, default=1.0, help="times real time")
    dm.add_argument("--url", help="a running server (its viewer on: SATTN_VIEWER=1); default: "
                    "start one on free ports")
    dm.add_argument("--seconds", type=float, default=0.0, help="stop after this long (0: never)")
    dm.set_defaults(fn=_demo)

    rp = sub.add_parser("replay", help="a rosbag2 of tracked people in, a bag of their "
                        "predictions out (pip install sattn[ros]; no ROS install)")
    rp.add_argument("in_bag", metavar="IN_BAG", help="rosbag2 folder (sqlite3 or MCAP)")
    rp.add_argument("out_bag", metavar="OUT_BAG", help="rosbag2 folder to write (new)")
    rp.add_argument("--topic", help="the topic of tracked people (default: the bag's one of "
                    "a replayed type)")
    rp.add_argument("--fixed-frame", default="odom",
                    help="the frame predictions are made and written in")
    rp.add_argument("--paths", type=int, default=10,
                    help="predicted paths per object, most probable first (1 to 10)")
    rp.add_argument("--storage", choices=("sqlite3", "mcap"),
                    help="OUT_BAG's storage (default IN_BAG's)")
    rp.add_argument("--realtime", action="store_true",
                    help="pace the replay by the bag's times (default: as fast as it computes)")
    rp.add_argument("--model", help="checkpoint (default the shipped all.pt)")
    rp.add_argument("--device", default="cpu", help="cpu, cuda or auto")
    rp.add_argument("--threads", type=int, default=0, help="torch threads (0: default)")
    rp.add_argument("--quiet", action="store_true", help="no progress bar")
    rp.set_defaults(fn=_replay)

    t = sub.add_parser("train", help="train a model on one leave-one-out fold")
    t.add_argument("--arch", choices=ARCHS, default=TRAIN.arch,
                   help="Social Attention, or the paper's baselines Social LSTM and LSTM")
    t.add_argument("--fold", choices=(*FOLDS, "all"), required=True,
                   help="a leave-one-out fold, or all: every scene's train split (serving)")
    t.add_argument("--out", help="checkpoint path (default runs/FOLD.pt, runs/ARCH/FOLD.pt)")
    t.add_argument("--epochs", type=int, default=TRAIN.epochs)
    t.add_argument("--stride", type=int, default=TRAIN.stride,
                   help="steps between training windows")
    t.add_argument("--batch", type=int, default=TRAIN.batch)
    t.add_argument("--lr", type=float, default=TRAIN.lr)
    t.add_argument("--lr-schedule", choices=("constant", "cosine"), default=TRAIN.lr_schedule)
    t.add_argument("--decay-epochs", type=int, default=TRAIN.decay_epochs,
                   help="constant schedule: its last N epochs decay on a cosine to lr / 20")
    t.add_argument("--clip", type=float, default=TRAIN.clip, help="gradient norm clip")
    t.add_argument("--seed", type=int, default=TRAIN.seed)
    t.add_argument("--bf16", action="store_true", help="bf16 autocast")
    t.add_argument("--no-augment", action="store_true", help="no rotation/flip augmentation")
    t.add_argument("--teacher-forcing", action="store_true",
                   help="feed ground truth on the predicted steps too (the paper's training)")
    t.add_argument("--all-steps", action="store_true",
                   help="loss on all 19 transitions, not only the 12 predicted ones")
    t.add_argument("--ema", type=float, default=TRAIN.ema,
                   help="evaluate and keep an exponential moving average of the weights (decay)")
    t.add_argument("--ade-weight", type=float, default=TRAIN.ade_weight,
                   help="add this times the mean's displacement error (m) to the NLL")
    t.add_argument("--paper", action="store_true",
                   help="the paper's variant: absolute node positions, m/sqrt(d) scores")
    t.add_argument("--head", choices=("rollout", "modes"), default="rollout",
                   help="the paper's step-by-step rollout, or K anchored modes at once")
    t.add_argument("--agent-frame", action="store_true",
                   help="inputs in each pedestrian's own frame (rotation-equivariant)")
    t.add_argument("--model-config", help='JSON of ModelConfig fields, e.g. {"input_scale": 2}')
    t.add_argument("--weight-decay", type=float, default=TRAIN.weight_decay,
                   help="decoupled weight decay (AdamW); 0: Adam")
    t.add_argument("--speed-scale", type=float, default=TRAIN.speed_scale,
                   help="augment: scale each window's motion by U(1 - s, 1 + s)")
    t.add_argument("--val-stride", type=int, default=TRAIN.val_stride)
    t.add_argument("--max-windows", type=int, default=TRAIN.max_windows,
                   help="first N training windows only")
    t.add_argument("--threads", type=int, default=TRAIN.threads, help="torch threads (0: default)")
    t.add_argument("--init", help="start from this checkpoint's weights (same architecture; "
                   "the modes head's anchors and base are fitted afresh to the fold)")
    t.add_argument("--data", help=DATA_HELP)
    t.add_argument("--resume", action="store_true", help="continue from OUT.resume.pt")
    t.set_defaults(fn=_train)

    e = sub.add_parser("evaluate", help="ADE/FDE on test splits, with constant velocity")
    e.add_argument("--fold", choices=(*FOLDS, "all"), default="all")
    e.add_argument("--arch", nargs="+", choices=ARCHS,
                   help="architectures to evaluate, each with its shipped leave-one-out "
                   "checkpoints (default social-attention, or the --model checkpoint's)")
    e.add_argument("--model", help="checkpoint (default: each fold's shipped checkpoint)")
    e.add_argument("--head", choices=HEADS, default="modes",
                   help="which shipped checkpoints: the modes head, or the paper's rollout")
    e.add_argument("--protocol", choices=("sgan", "paper"), default="sgan")
    e.add_argument("--samples", type=int, default=20, help="K for best-of-K (0: none)")
    e.add_argument("--seed", type=int, default=0, help="seed of the sampled futures")
    e.add_argument("--stride", type=int, default=1, help="steps between test windows")
    e.add_argument("--split", choices=("test", "val"), default="test")
    e.add_argument("--sampling", choices=("marginal", "feedback"), default="marginal",
                   help="futures from the per-step Gaussians of the most-likely rollout, or "
                   "by feeding each sample back (the paper's inference)")
    e.add_argument("--bf16", action="store_true", help="bf16 autocast")
    e.add_argument("--device", default="cpu")
    e.add_argument("--data", help=DATA_HELP)
    e.add_argument("--json", help="also write the results as JSON here")
    e.add_argument("--scenes", nargs="+", metavar="FILE",
                   help="score these `frame ped x y` files (any crowd; tabs, spaces or commas) "
                   "with --model, default the served model/checkpoints/all.pt, instead of the "
                   "folds")
    e.add_argument("--frame-s", type=float,
                   help="with --scenes: seconds per frame id (0.04 for a 25 fps video's frame "
                   "numbers, as ETH/UCY's), to put the files on the 0.4 s grid by time; "
                   "default: each distinct frame is one 0.4 s step")
    e.set_defaults(fn=_evaluate)

    d = sub.add_parser(
        "data", help="download the public ETH/UCY files (needs internet), or check a copy")
    d.add_argument("action", choices=("download", "check"))
    d.add_argument("--dest", default="data/eth_ucy", help="where download puts the data")
    d.add_argument("--url", default=None, help="zip of the Social-GAN datasets/ folder")
    d.add_argument("--data", help="root to check (default $SATTN_DATA, else the packaged copy)")
    d.set_defaults(fn=_data)

    b = sub.add_parser("bench", help="benchmarks")
    bsub = b.add_subparsers(dest="what", required=True)
    bm = bsub.add_parser("model", help="model step/rollout/window speed and GFLOP/s")
    bm.add_argument("--crowd", type=int, nargs="*", default=[5, 10, 20, 50, 128, 256, 512],
                    help="agent counts of the crowd-scale table (modes head, dense against "
                    "neighbourhoods, batch 1); none: skip it")
    bm.add_argument("--neighbours", type=int, help="k of the neighbourhoods (default: the "
                    "served checkpoint's)")
    bm.add_argument("--radius", type=float, help="R of the neighbourhoods, metres, 0: no limit "
                    "(default: the served checkpoint's)")
    bm.add_argument("--dense-max", type=int, default=512,
                    help="the largest N the dense graph is timed at")
    bm.add_argument("--device", default="cpu", help="cpu, cuda or auto")
    bm.add_argument("--agents", type=int, nargs="*", default=[5, 10, 20, 50],
                    help="agent counts of the rollout-head table; none: skip it")
    bm.add_argument("--batches", type=int, nargs="+", default=[1, 32],
                    help="batch sizes of the rollout-head table")
    bm.add_argument("--repeats", type=int, default=5)
    bm.add_argument("--threads", type=int, default=0)
    bm.add_argument("--json", help="also write the numbers as JSON here (results/bench.json)")
    bm.set_defaults(fn=_bench)
    bl = bsub.add_parser("load", help="a server under S gRPC streams at 10 Hz, batching on and off")
    bl.add_argument("--sessions", type=int, nargs="+", default=[32, 64, 1])
    bl.add_argument("--agents", type=int, nargs="+", default=[10, 10, 10],
                    help="pedestrians per session, one per --sessions entry")
    bl.add_argument("--window-agents", type=int, nargs="+", default=[0, 0, 128],
                    help="a window Predict of this many pedestrians every second beside the "
                    "streams, one per --sessions entry (0: none)")
    bl.add_argument("--capacity", type=int, nargs="*", default=[10, 50],
                    help="pedestrians per session to find the most sessions for (p99 under "
                    "100 ms), batching on and off; none: skip")
    bl.add_argument("--bf16", action="store_true", help="serve with precision bf16")
    bl.add_argument("--calls", type=int, default=200,
                    help="calls per transport in the per-call overhead table (0: skip)")
    bl.add_argument("--seconds", type=float, default=10.0, help="duration of each run")
    bl.add_argument("--rate", type=float, default=10.0, help="frames per second per session")
    bl.add_argument("--batching", choices=("both", "on", "off"), default="both")
    bl.add_argument("--device", default="cpu")
    bl.add_argument("--threads", type=int, default=0)
    bl.add_argument("--json", help="also write the numbers as JSON here (results/load.json)")
    bl.add_argument("--model", help="checkpoint to serve (default the shipped all.pt)")
    bl.set_defaults(fn=_bench_load)

    bs = bsub.add_parser("soak", help="sessions created, streamed and dropped for M minutes; "
                         "the server's memory every minute")
    bs.add_argument("--minutes", type=float, default=10.0)
    bs.add_argument("--concurrency", type=int, default=32, help="sessions going at a time")
    bs.add_argument("--agents", type=int, default=10, help="pedestrians per session")
    bs.add_argument("--every", type=float, default=60.0, help="seconds between reports")
    bs.add_argument("--threads", type=int, default=0)
    bs.add_argument("--json", help="also write the numbers as JSON here")
    bs.set_defaults(fn=_bench_soak)

    p.description = ("Social Attention trajectory prediction for robots in crowds: "
                     f"{', '.join(sub.choices)}.")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.fn(args))
    except (FileNotFoundError, ValueError) as err:
        print(f"sattn: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
