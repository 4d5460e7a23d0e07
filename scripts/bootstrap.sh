#!/usr/bin/env bash
# What `./run serve` and `./run test` need, made where it is missing (.ci/run calls it too):
#   serve: .venv with the pinned torch (the CPU build unless SATTN_TORCH_INDEX says otherwise),
#          the SDK and the project;
#   test:  the same with the dev extras, Debian's nginx and chromium and Node's npm (the tests drive
#          them), and the Node gRPC client's packages (tests/client/node).
# A stamp per part (a hash of the files it was made from) lets a second run start at once.
set -euo pipefail
cd "$(dirname "$0")/.."

what="${1:-serve}"
case "$what" in serve|test) ;; *) echo "usage: scripts/bootstrap.sh [serve|test]" >&2; exit 2 ;; esac
TORCH_VERSION=2.13.0
# The CPU build by default; SATTN_TORCH_INDEX=https://download.pytorch.org/whl/cu126 (say) takes a
# CUDA build, and SATTN_TORCH_INDEX= (empty) whatever the default package index serves.
TORCH_INDEX="${SATTN_TORCH_INDEX-https://download.pytorch.org/whl/cpu}"
PYTHON="${SATTN_PYTHON:-python3}"
VENV=.venv
say() { echo "bootstrap: $*" >&2; }
stamp_ok() { [ -f "$VENV/.stamp-$1" ] && [ "$(cat "$VENV/.stamp-$1")" = "$2" ]; }
stamp() { echo "$2" > "$VENV/.stamp-$1"; }
digest() { cat "$@" | sha256sum | cut -c1-16; }
as_root() { if [ "$(id -u)" = 0 ]; then "$@"; else sudo "$@"; fi; }
apt_updated=""
apt_install() {
  [ -n "$apt_updated" ] || { say "apt-get update"; as_root apt-get update -qq; apt_updated=1; }
  say "apt-get install $*"
  DEBIAN_FRONTEND=noninteractive as_root apt-get install -y -qq "$@" >/dev/null
}

# 1. The virtual environment (Debian's Python needs python3-venv for it).
if [ ! -x "$VENV/bin/python" ]; then
  "$PYTHON" -c 'import sys; assert sys.version_info >= (3, 11), sys.version' \
    || { say "sattn needs Python 3.11 or newer as $PYTHON (set SATTN_PYTHON)"; exit 1; }
  "$PYTHON" -m venv "$VENV" 2>/dev/null || {
    rm -rf "$VENV"; apt_install "python3-venv" && "$PYTHON" -m venv "$VENV"; }
  say "made $VENV"
fi
pip=("$VENV/bin/python" -m pip --disable-pip-version-check)

# 2. torch, pinned, before the project: a plain `torch` requirement would pull a CUDA build.
if ! "$VENV/bin/python" -c "import torch" 2>/dev/null; then
  if [ -n "$TORCH_INDEX" ] && "$VENV/bin/python" -c "import sys, urllib.request
urllib.request.urlopen(sys.argv[1], timeout=5)" "$TORCH_INDEX/" 2>/dev/null; then
    say "torch $TORCH_VERSION from $TORCH_INDEX"
    "${pip[@]}" install -q --no-deps --index-url "$TORCH_INDEX" "torch==$TORCH_VERSION"
  else
    [ -z "$TORCH_INDEX" ] || say "$TORCH_INDEX does not answer: torch from the default package index"
  fi
  "${pip[@]}" install -q "torch==$TORCH_VERSION" 2> >(grep -v "is ignored: it is neither" >&2)
  "$VENV/bin/python" -W ignore -c "import torch; print('bootstrap: torch', torch.__version__,
      'CUDA ' + torch.version.cuda if torch.version.cuda else 'CPU build')" >&2
fi

# 3. The SDK and the project, editable (the dev extras for the tests).
extras=""; [ "$what" = test ] && extras="[dev]"
sum=$(digest pyproject.toml clients/python/pyproject.toml)
if ! stamp_ok "project$extras" "$sum"; then
  say "installing the SDK and sattn$extras"
  "${pip[@]}" install -q -e ./clients/python -e ".$extras" 2> >(grep -v "is ignored: it is neither" >&2)
  stamp "project$extras" "$sum"
fi
[ "$what" = test ] || exit 0

# 4. What the tests drive: nginx (tests/deploy), chromium (the viewer's browser test), Node and npm
#    (a gRPC client in another language, tests/client/node).
want=()
command -v nginx >/dev/null || [ -x /usr/sbin/nginx ] || want+=(nginx-light)
command -v chromium >/dev/null || want+=(chromium)
{ command -v node >/dev/null && command -v npm >/dev/null; } || want+=(nodejs npm)
[ ${#want[@]} -eq 0 ] || apt_install "${want[@]}"
sum=$(digest tests/client/node/package-lock.json)
if ! stamp_ok node "$sum" || [ ! -d tests/client/node/node_modules ]; then
  say "npm ci in tests/client/node"
  (cd tests/client/node && npm ci --no-audit --no-fund --loglevel=error)
  stamp node "$sum"
fi
