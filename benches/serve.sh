#!/usr/bin/env bash
# The serving benchmark of issue 15 with its external load generator: installs
# wrk (Debian's package) when missing, then runs `relume bench serve` RUNS
# times (default 3) and prints each run's table and the median of every figure
# across the runs. Extra arguments go to `relume bench serve`.
#
#   benches/serve.sh [RUNS=3] [-- bench serve options, e.g. --size 4096 --seconds 3]
#   (env RELUME=path/to/relume; default: the release build of this checkout)
set -euo pipefail
runs="${1:-3}"
shift || true
[ "${1:-}" = "--" ] && shift
here="$(cd "$(dirname "$0")/.." && pwd)"
relume="${RELUME:-${CARGO_TARGET_DIR:-$here/target}/release/relume}"
[ -x "$relume" ] || { echo "build first: cargo build --release (or set RELUME)"; exit 1; }
if ! command -v wrk >/dev/null 2>&1; then
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq wrk >/dev/null
fi
out="$(mktemp -d)"
trap 'rm -rf "$out"' EXIT
for r in $(seq 1 "$runs"); do
    echo "== run $r of $runs"
    "$relume" bench serve --load-generator wrk --json "$out/run$r.json" "$@"
done
python3 - "$out" "$runs" <<'PY'
import json, statistics, sys, pathlib
runs = [json.loads(p.read_text()) for p in sorted(pathlib.Path(sys.argv[1]).glob("run*.json"))]
def med(f):
    return statistics.median(f(r) for r in runs)
print(f"\nmedians of {len(runs)} runs ({runs[0]['machine']}; load generator: {runs[0]['load_generator']})")
floor = med(lambda r: r["floor_ms"])
rows = [
    ("floor: JPEG encode alone (ms)", floor, ""),
    ("tile never requested before, 1 client, p50 (ms)", med(lambda r: r["cold_tile"]["p50_ms"]), f"target ≤ {2 * floor + 0.2:.3f}"),
    ("decoded tile, new light, 1 client, p50 (ms)", med(lambda r: r["cold"]["p50_ms"]), f"target ≤ {floor + 0.15:.3f}"),
    ("repeated lights, 1 client, p50 (ms)", med(lambda r: r["warm"]["p50_ms"]), ""),
    (f"{runs[0]['clients']} clients, tiles/s", med(lambda r: r["concurrent"]["per_second"]),
     f"target ≥ {0.4 * med(lambda r: r['floor_throughput']):.0f}"),
    (f"{runs[0]['clients']} clients, errors", med(lambda r: r["concurrent"]["errors"]), "target 0"),
    ("read of a stored tile alone (ms)", med(lambda r: r["read_ms"]), ""),
    ("decode of the stored tile alone, same tile (ms)", med(lambda r: r["decode_ms"]), ""),
    ("decode of the stored tile alone, each tile once (ms)", med(lambda r: r["decode_new_ms"]), ""),
    ("decode alone, each tile once, into a touched spare (ms)", med(lambda r: r["decode_spare_ms"]), ""),
    ("zstd alone on the tile's colour and coefficient blocks (ms)", med(lambda r: r["zstd_ms"]), ""),
    ("server's evaluator alone (ms)", med(lambda r: r["relight8_ms"]), ""),
    ("preview large ÷ small", med(lambda r: r["preview_large_ms"] / max(r["preview_small_ms"], 1e-9)), "target ≤ 1.5"),
    (f"cold {runs[0]['cold_preview_width']}² preview (ms)", med(lambda r: r["cold_preview_ms"]),
     f"target ≤ {16 * med(lambda r: r['cold_tile']['p50_ms']):.3f}"),
    ("RSS after the concurrent phase (MiB)", med(lambda r: r["rss_mib"]), ""),
]
for name, v, t in rows:
    print(f"| {name} | {v:.3f} | {t} |")
# The server's own stage profile (mean ms per computed response, per run;
# the median of the runs' means), and what the client saw beyond the stages.
for phase, latency, label in [("cold_tile_stages", "cold_tile", "tile never requested before"),
                              ("cold_stages", "cold", "decoded tile")]:
    names = [n for n, _ in runs[0][phase]["stages_ms"]]
    stage = lambda r, n: dict(r[phase]["stages_ms"])[n]
    cells = [f"{n} {med(lambda r: stage(r, n)):.3f}" for n in names]
    total = med(lambda r: sum(ms for _, ms in r[phase]["stages_ms"]))
    beyond = med(lambda r: r[latency]["p50_ms"] - sum(ms for _, ms in r[phase]["stages_ms"]))
    print(f"| server stages, {label} (ms) | {', '.join(cells)}; sum {total:.3f} | p50 − sum {beyond:.3f} |")
PY
