#!/usr/bin/env bash
# Runs every fuzz target for a bounded time (default 60 s each) and reports
# executions and crashes. Needs cargo-fuzz (`cargo install cargo-fuzz`); on a
# stable toolchain RUSTC_BOOTSTRAP=1 enables the sanitizer flags it needs.
# Crashes land in fuzz/artifacts/TARGET/; turn each into a regression test.
set -u
cd "$(dirname "$0")"
seconds="${1:-60}"
targets="${TARGETS:-lp capture_json capture_archive texture_archive ptm tile query}"
export RUSTC_BOOTSTRAP=1
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-/work/target-fuzz}"
cargo fuzz build -O --debug-assertions $targets >/dev/null 2>&1 || cargo fuzz build -O --debug-assertions || exit 1
status=0
for t in $targets; do
  mkdir -p "corpus/$t"
  log="$(mktemp)"
  cargo fuzz run -O --debug-assertions "$t" "corpus/$t" -- \
    -max_total_time="$seconds" -rss_limit_mb=2048 -max_len=65536 -print_final_stats=1 >"$log" 2>&1
  rc=$?
  execs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$log" | grep -o '[0-9]*$' | tail -1)
  crashes=$(ls "artifacts/$t" 2>/dev/null | wc -l)
  echo "$t: ${seconds}s, ${execs:-?} executions, exit $rc, artifacts $crashes"
  [ "$rc" -ne 0 ] && { status=1; tail -30 "$log"; }
  rm -f "$log"
done
exit $status
