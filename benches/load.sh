#!/usr/bin/env bash
# Load test of `relume serve` on loopback, bounded in time and requests; stops
# by itself. Concurrent relight previews, relit tiles, raw tiles and manifests
# while uploads (and their fits) go on. Reports throughput, p50/p99 latency and
# status counts per kind, and the server's RSS sampled every second (it must
# plateau). 5xx other than 503 are errors; 503 is the overload answer.
#
#   benches/load.sh [SECONDS=60] [CLIENTS=8]    (env RELUME=path/to/relume,
#                                                MAX_REQUESTS per client, default 100000)
set -euo pipefail
seconds="${1:-60}"
clients="${2:-8}"
max_requests="${MAX_REQUESTS:-100000}"
here="$(cd "$(dirname "$0")/.." && pwd)"
relume="${RELUME:-${CARGO_TARGET_DIR:-$here/target}/release/relume}"
[ -x "$relume" ] || { echo "build first: cargo build --release (or set RELUME)"; exit 1; }
work="$(mktemp -d)"
port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
base="http://127.0.0.1:$port"
pids=()
cleanup() {
  for p in "${pids[@]:-}"; do kill "$p" 2>/dev/null || true; done
  [ -n "${server:-}" ] && kill "$server" 2>/dev/null && wait "$server" 2>/dev/null || true
  rm -rf "$work"
}
trap cleanup EXIT

"$relume" serve --bind "127.0.0.1:$port" --data "$work/data" >"$work/server.log" 2>&1 &
server=$!
for _ in $(seq 200); do curl -sf "$base/readyz" >/dev/null && break; sleep 0.05; done

echo "synthesising captures..."
"$relume" synth --scene bumps --size 1024 --held 0 --format jpeg -o "$work/big.zip" >/dev/null 2>&1
for s in $(seq 1 6); do
  "$relume" synth --scene lambert --size 256 --lights 24 --held 0 --format jpeg --seed "$((s + 100))" -o "$work/up$s.zip" >/dev/null 2>&1
done
ids=$(curl -sf -X POST -H 'Content-Type: application/zip' --data-binary "@$work/big.zip" "$base/v1/textures?name=load")
tex=$(python3 -c 'import json,sys; print(json.loads(sys.argv[1])["texture_id"])' "$ids")
job=$(python3 -c 'import json,sys; print(json.loads(sys.argv[1])["job_id"])' "$ids")
for _ in $(seq 600); do
  st=$(curl -sf "$base/v1/jobs/$job" | python3 -c 'import json,sys; print(json.load(sys.stdin)["state"])')
  [ "$st" = succeeded ] && break
  [ "$st" = failed ] && { echo "fit failed"; exit 1; }
  sleep 0.1
done
echo "texture $tex ready; loading for ${seconds}s with $clients clients + 1 uploader"

deadline=$(( $(date +%s) + seconds ))
worker() { # kind, index
  local kind=$1 i=$2 n=0 out="$work/lat-$1-$2"
  while [ "$(date +%s)" -lt "$deadline" ] && [ $n -lt "$max_requests" ]; do
    n=$((n + 1))
    local az=$(( (RANDOM % 3600) )) el=$(( 100 + RANDOM % 790 ))
    local light="$((az / 10)).$((az % 10)):$((el / 10)).$((el % 10))"
    case $kind in
      relight) url="$base/v1/textures/$tex/relight?light=$light&width=256&format=jpeg" ;;
      relit_tile) url="$base/v1/textures/$tex/tiles/0/$((RANDOM % 4))/$((RANDOM % 4))/relit.jpg?light=$light" ;;
      tile) url="$base/v1/textures/$tex/tiles/$((RANDOM % 2))/$((RANDOM % 2))/$((RANDOM % 2))" ;;
      manifest) url="$base/v1/textures/$tex" ;;
    esac
    curl -s -o /dev/null -w "%{http_code} %{time_total}\n" "$url" >>"$out" || echo "000 0" >>"$out"
  done
}
uploader() {
  local n=0 out="$work/lat-upload-0"
  while [ "$(date +%s)" -lt "$deadline" ]; do
    n=$((n + 1))
    f="$work/up$(( (n - 1) % 6 + 1 )).zip"
    # a new name each time; the same bytes re-uploaded answer 200 (dedupe), so
    # after six uploads the fits stop and the uploads become hash look-ups
    curl -s -o /dev/null -w "%{http_code} %{time_total}\n" -X POST -H 'Content-Type: application/zip' \
      --data-binary "@$f" "$base/v1/textures?name=u$n" >>"$out" || echo "000 0" >>"$out"
    sleep 1
  done
}
sampler() {
  while [ "$(date +%s)" -lt "$deadline" ]; do
    awk '/VmRSS/ {print $2}' "/proc/$server/status" >>"$work/rss"
    sleep 1
  done
}
sampler & pids+=($!)
uploader & pids+=($!)
kinds=(relight relit_tile tile manifest)
for c in $(seq 0 $((clients - 1))); do
  worker "${kinds[$((c % 4))]}" "$c" & pids+=($!)
done
wait "${pids[@]}" 2>/dev/null || true
pids=()
hwm=$(awk '/VmHWM/ {print $2}' "/proc/$server/status")

python3 - "$work" "$seconds" "$hwm" <<'PY'
import glob, os, sys, collections
work, seconds, hwm = sys.argv[1], float(sys.argv[2]), int(sys.argv[3])
by = collections.defaultdict(list)
codes = collections.defaultdict(collections.Counter)
for f in glob.glob(os.path.join(work, "lat-*")):
    kind = os.path.basename(f).split("-")[1]
    for line in open(f):
        c, t = line.split()
        codes[kind][c] += 1
        if c.startswith("2") or c == "304":
            by[kind].append(float(t) * 1000)
def pct(v, p):
    v = sorted(v); return v[min(len(v) - 1, int(p / 100 * len(v)))] if v else float("nan")
print(f"{'kind':<11} {'ok':>7} {'req/s':>8} {'p50 ms':>8} {'p99 ms':>8}  status counts")
bad = 0
for kind in sorted(codes):
    v = by[kind]
    print(f"{kind:<11} {len(v):>7} {len(v)/seconds:>8.1f} {pct(v,50):>8.1f} {pct(v,99):>8.1f}  {dict(codes[kind])}")
    bad += sum(n for c, n in codes[kind].items() if c.startswith("5") and c != "503" or c == "000")
rss = [int(x) for x in open(os.path.join(work, "rss")).read().split()]
q = [rss[int(i * (len(rss) - 1) / 4)] // 1024 for i in range(5)] if rss else []
print(f"RSS MB at 0/25/50/75/100% of the run: {q}; peak (VmHWM) {hwm // 1024} MB")
print(f"errors (5xx other than 503, or no answer): {bad}")
sys.exit(1 if bad else 0)
PY
