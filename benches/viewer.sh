#!/usr/bin/env bash
# Web viewer benchmark in headless Debian chromium (SwiftShader: software
# WebGL on the CPU, so these are CPU numbers, far below a real GPU). Fits a
# synthetic 4096×4096 texture once (kept in target/bench/viewer/ for reruns),
# serves it on loopback, and runs tests/browser/bench.mjs: the time from page
# load to the first complete frame of a 1920×1080 view, then frames per second
# while the light moves every frame (tiles cached), and the page's CPU time
# per frame (JavaScript: view maths, tile bookkeeping, uniforms, draw calls).
#
#   benches/viewer.sh [FRAMES=120]     (env RELUME=path/to/relume, RELUME_CHROMIUM)
# Needs chromium (apt-get install chromium) and `npm ci` in tests/browser.
set -euo pipefail
frames="${1:-120}"
here="$(cd "$(dirname "$0")/.." && pwd)"
relume="${RELUME:-${CARGO_TARGET_DIR:-$here/target}/release/relume}"
[ -x "$relume" ] || { echo "build first: cargo build --release (or set RELUME)"; exit 1; }
[ -d "$here/tests/browser/node_modules" ] || { echo "run npm ci in tests/browser first"; exit 1; }
work="$here/target/bench/viewer"
mkdir -p "$work"
port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
base="http://127.0.0.1:$port"
cleanup() {
  [ -n "${server:-}" ] && kill "$server" 2>/dev/null && wait "$server" 2>/dev/null || true
}
trap cleanup EXIT

if [ ! -f "$work/big.zip" ]; then
  echo "synthesising a 4096² capture (once)..."
  "$relume" synth --scene bumps --size 4096 --lights 16 --held 0 -o "$work/big.zip.part" >/dev/null 2>&1
  mv "$work/big.zip.part" "$work/big.zip"
fi
"$relume" serve --bind "127.0.0.1:$port" --data "$work/data" >"$work/server.log" 2>&1 &
server=$!
for _ in $(seq 400); do curl -sf "$base/readyz" >/dev/null && break; sleep 0.05; done
# the same archive again answers 200 with the texture already fitted
ids=$(curl -sf -X POST -H 'Content-Type: application/zip' --data-binary "@$work/big.zip" "$base/v1/textures?name=viewer-bench")
tex=$(python3 -c 'import json,sys; print(json.loads(sys.argv[1])["texture_id"])' "$ids")
job=$(python3 -c 'import json,sys; print(json.loads(sys.argv[1])["job_id"])' "$ids")
echo "fitting (once; minutes for 4096²)..."
for _ in $(seq 3600); do
  state=$(curl -sf "$base/v1/jobs/$job" | python3 -c 'import json,sys; print(json.load(sys.stdin)["state"])')
  [ "$state" = succeeded ] && break
  [ "$state" = failed ] && { curl -s "$base/v1/jobs/$job"; exit 1; }
  sleep 1
done
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), $(/usr/bin/chromium --version 2>/dev/null | head -1)"
node "$here/tests/browser/bench.mjs" "$base" "$tex" "$frames"
