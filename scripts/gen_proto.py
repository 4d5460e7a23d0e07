"""Generate the Python gRPC code of proto/ into the SDK (committed); --check fails when stale."""

from __future__ import annotations

import argparse
import difflib
import sys
import tempfile
from pathlib import Path

from grpc_tools import protoc

ROOT = Path(__file__).resolve().parents[1]
PROTO_ROOT = ROOT / "proto"
PROTO = "sattn/v1/predictor.proto"
OUT = ROOT / "clients/python/sattn_client/proto"
FILES = ("predictor_pb2.py", "predictor_pb2.pyi", "predictor_pb2_grpc.py")
HEADER = "# Generated from proto/sattn/v1/predictor.proto by scripts/gen_proto.py. Do not edit.\n"


def generate(dest: Path) -> dict[str, str]:
    """Run protoc into dest; the generated files' text, with imports made package-relative."""
    with tempfile.TemporaryDirectory() as tmp:
        args = ["protoc", f"-I{PROTO_ROOT}", f"--python_out={tmp}", f"--pyi_out={tmp}",
                f"--grpc_python_out={tmp}", PROTO]
        if protoc.main(args) != 0:
            raise SystemExit("protoc failed")
        out: dict[str, str] = {}
        for name in FILES:
            text = (Path(tmp) / "sattn/v1" / name).read_text()
            text = text.replace("from sattn.v1 import predictor_pb2", "from . import predictor_pb2")
            out[name] = HEADER + text
    dest.mkdir(parents=True, exist_ok=True)
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--check", action="store_true", help="compare with the committed code only")
    a = p.parse_args()
    fresh = generate(OUT)
    stale = []
    for name, text in fresh.items():
        path = OUT / name
        old = path.read_text() if path.exists() else ""
        if old == text:
            continue
        stale.append(name)
        if a.check:
            sys.stdout.writelines(difflib.unified_diff(
                old.splitlines(True), text.splitlines(True), str(path), "fresh"))
        else:
            path.write_text(text)
    if a.check and stale:
        print(f"stale generated code: {', '.join(stale)}; run python scripts/gen_proto.py")
        return 1
    print("generated code is up to date" if a.check else f"wrote {len(stale)} file(s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
