"""Pack an ETH/UCY copy in the standard 82-file layout into the compact copy the package ships.

    python research/data/pack_data.py SRC [DEST]    # DEST defaults to sattn/data/eth_ucy

SRC holds `<fold>/<split>/*.txt`, `raw/*.txt`, `SHA256SUMS` and `PROVENANCE.md` (as
shared/data/eth_ucy does). Every file that SHA256SUMS lists is checked against its sum; each
distinct content is written once as `files/<name>.txt.gz` (gzip level 9, mtime 0: the same input
gives the same bytes), and `manifest.json` maps every listed path to its stored file. SHA256SUMS
is copied as it is; PROVENANCE.md gets a paragraph on top that describes the compact layout.
Needs only the standard library.
"""

from __future__ import annotations

import argparse
import gzip
import hashlib
import json
from pathlib import Path, PurePosixPath

ROOT = Path(__file__).resolve().parents[2]
MANIFEST = "manifest.json"  # the name model/data.py looks for


def header(n_paths: int, n_stored: int, sizes: dict[str, int]) -> str:
    """The paragraph put on top of the copied PROVENANCE.md; sizes in bytes."""
    return f"""\
**This folder, `sattn/data/eth_ucy`, is a compact copy** of the {n_paths} files described in the \
note below. Each of the {n_stored} distinct file contents is stored once, gzip-compressed \
(level 9, mtime 0), as `files/<name>.txt.gz`, and `manifest.json` maps each of the {n_paths} \
paths of the standard layout (`eth/train/biwi_hotel_train.txt`, `raw/biwi_eth.txt`, ...) to its \
stored file; `model/data.py` reads the stored files directly. The {n_paths} files hold \
{sizes["listed"]:,} bytes, {sizes["distinct"]:,} of them distinct, stored in \
{sizes["stored"]:,} bytes. `SHA256SUMS` is the source's, unchanged: it lists the sums of the \
uncompressed files under those paths, and `sattn data check` verifies them. The copy was made \
with `python research/data/pack_data.py SRC` from the standard-layout copy the note describes \
(`shared/data/eth_ucy`); running it again gives the same bytes. Where the note says \
`data/eth_ucy/<path>`, read a path of the manifest.

"""


def read_sums(path: Path) -> dict[str, str]:
    """Relative path -> sha256, from a `sha256sum` listing."""
    out = {}
    for line in path.read_text().splitlines():
        digest, name = line.split(maxsplit=1)
        out[name.lstrip("*").removeprefix("./")] = digest
    return out


def pack(src: Path, dest: Path) -> dict[str, int]:
    """Write the compact copy of src into dest; return sizes in bytes."""
    sums = read_sums(src / "SHA256SUMS")
    stored: dict[str, str] = {}  # sha256 -> stored file, relative to dest
    manifest: dict[str, str] = {}
    blobs: dict[str, bytes] = {}
    sizes = {"listed": 0, "distinct": 0}
    for rel in sorted(sums):
        data = (src / rel).read_bytes()
        digest = hashlib.sha256(data).hexdigest()
        if digest != sums[rel]:
            raise SystemExit(f"{src / rel}: sha256 {digest} is not the one in SHA256SUMS")
        sizes["listed"] += len(data)
        if digest not in stored:
            name = f"files/{PurePosixPath(rel).name}.gz"
            if name in blobs:
                raise SystemExit(f"two different contents are named {PurePosixPath(rel).name}")
            stored[digest] = name
            blobs[name] = gzip.compress(data, compresslevel=9, mtime=0)
            sizes["distinct"] += len(data)
        manifest[rel] = stored[digest]

    (dest / "files").mkdir(parents=True, exist_ok=True)
    for old in (dest / "files").glob("*.gz"):
        if f"files/{old.name}" not in blobs:
            old.unlink()
    for name, blob in blobs.items():
        (dest / name).write_bytes(blob)
    (dest / MANIFEST).write_text(json.dumps({"files": manifest}, indent=1, sort_keys=True) + "\n")
    (dest / "SHA256SUMS").write_bytes((src / "SHA256SUMS").read_bytes())
    sizes["stored"] = sum(len(b) for b in blobs.values())
    provenance = (src / "PROVENANCE.md").read_text()
    (dest / "PROVENANCE.md").write_text(header(len(manifest), len(blobs), sizes) + provenance)
    sizes["copy"] = sum(f.stat().st_size for f in dest.rglob("*") if f.is_file())
    return sizes


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("src", type=Path, help="a copy in the standard 82-file layout")
    p.add_argument("dest", type=Path, nargs="?", default=ROOT / "sattn" / "data" / "eth_ucy")
    a = p.parse_args(argv)
    s = pack(a.src, a.dest)
    mb = 1e6
    print(f"{s['listed'] / mb:.2f} MB in the listed files, {s['distinct'] / mb:.2f} MB distinct, "
          f"{s['stored'] / mb:.2f} MB stored gzipped; the copy is {s['copy'] / mb:.2f} MB")


if __name__ == "__main__":
    main()
