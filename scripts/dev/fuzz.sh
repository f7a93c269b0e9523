#!/usr/bin/env bash
# Bounded cargo-fuzz run of every reader of untrusted input (docs/fuzzing.md):
#   bash scripts/dev/fuzz.sh [SECONDS_PER_TARGET]   (default 60; FUZZ_SECONDS works too)
#   bash scripts/dev/fuzz.sh --smoke                (10 s per target; FUZZ_SMOKE=1 scripts/test.sh)
#   FUZZ_TARGETS="npy ply_body" bash scripts/dev/fuzz.sh 30
# CI itself does not fuzz: cargo test replays fuzz/corpus through fuzz/checks.rs (stable).
# Each target first replays its committed corpus (fuzz/corpus/<target>: seeds and every past
# crash, which must all pass), then fuzzes for the given time with -timeout=10 s per input and
# -rss_limit_mb/-malloc_limit_mb=2048, so a hang or an unbounded allocation is a finding too.
# New corpus entries go to fuzz/work/<target> (not committed), findings to
# fuzz/artifacts/<target>/. Prints executions, corpus size and crashes per target, writes the
# same table to fuzz/work/last-run.txt, and exits 1 when any target crashed.
# Needs the nightly toolchain and cargo-fuzz; without them it prints "skipped: ..." and exits 0
# (REQUIRE_FUZZ=1 makes that a failure). cargo-fuzz is installed when missing unless
# FUZZ_NO_INSTALL=1.
set -euo pipefail
cd "$(dirname "$0")/../.."

secs="${FUZZ_SECONDS:-60}"
case "${1:-}" in
  --smoke) secs="${FUZZ_SECONDS:-10}" ;;
  "") ;;
  *[!0-9]*) echo "usage: $0 [SECONDS_PER_TARGET | --smoke]" >&2; exit 2 ;;
  *) secs="$1" ;;
esac
all_targets="ply_header ply_body npy cameras_json colmap_text colmap_bin labelme archive http_query http_json http_auth path_ids"
targets="${FUZZ_TARGETS:-$all_targets}"

skip() {
  if [ "${REQUIRE_FUZZ:-0}" = 1 ]; then
    echo "fuzz: $1 (REQUIRE_FUZZ=1)" >&2
    exit 1
  fi
  echo "skipped: $1"
  exit 0
}

command -v cargo >/dev/null || skip "no cargo"
cargo +nightly --version >/dev/null 2>&1 || skip "no nightly toolchain (rustup toolchain install nightly)"
# cargo-fuzz from PATH, else the pinned one installed on first use beside cargo-machete.
tools="${LIGHTSPLAT_CACHE:-$HOME/.cache/lightsplat}/tools"
export PATH="$PATH:$tools/bin"
if ! cargo fuzz --version >/dev/null 2>&1; then
  [ "${FUZZ_NO_INSTALL:-0}" = 1 ] && skip "cargo-fuzz is not installed (cargo install cargo-fuzz)"
  echo "fuzz: installing cargo-fuzz 0.13.2 into $tools" >&2
  cargo install --quiet --locked --root "$tools" cargo-fuzz --version 0.13.2 >&2 ||
    skip "cargo install cargo-fuzz failed"
fi

echo "fuzz: building the targets ($(cargo +nightly --version))" >&2
build_start=$SECONDS
(cd fuzz && cargo +nightly fuzz build) >&2
echo "fuzz: built in $((SECONDS - build_start)) s" >&2
bin_dir="fuzz/target/x86_64-unknown-linux-gnu/release"

# Targets that go through files (archive, the PLY stream) write them here: tmpfs when there is
# one, removed at exit whatever happens.
shm=/dev/shm
[ -d "$shm" ] && [ -w "$shm" ] || shm="${TMPDIR:-/tmp}"
TMPDIR="$(mktemp -d "$shm/lightsplat-fuzz.XXXXXX")"
export TMPDIR
log="$(mktemp "$TMPDIR/log.XXXXXX")"
trap 'rm -rf "$TMPDIR"' EXIT

mkdir -p fuzz/work
table="fuzz/work/last-run.txt"
{
  echo "date: $(date -u +%Y-%m-%dT%H:%MZ)  seconds per target: $secs  host cores: $(nproc)"
  printf '%-13s %12s %10s %8s %8s  %s\n' target executions exec/s corpus crashes artifacts
} > "$table"

failed=0
for t in $targets; do
  bin="$bin_dir/$t"
  [ -x "$bin" ] || { echo "fuzz: no binary for target $t" >&2; exit 2; }
  seeds="fuzz/corpus/$t"
  work="fuzz/work/$t"
  art="fuzz/artifacts/$t"
  mkdir -p "$work" "$art"
  marker="$TMPDIR/start-$t"
  touch "$marker"
  limits=(-timeout=10 -rss_limit_mb=2048 -malloc_limit_mb=2048 -artifact_prefix="$art/")
  status=0
  # Every committed input (seeds, past crashes) once: they must all pass.
  "$bin" "${limits[@]}" -runs=0 "$seeds" > "$log" 2>&1 || status=$?
  if [ "$status" = 0 ]; then
    "$bin" "${limits[@]}" -max_total_time="$secs" -print_final_stats=1 \
      "$work" "$seeds" > "$log" 2>&1 || status=$?
  fi
  execs=$(awk '/^stat::number_of_executed_units/ { print $NF }' "$log" | tail -1)
  rate=$(awk '/^stat::average_exec_per_sec/ { print $NF }' "$log" | tail -1)
  corpus=$(find "$work" "$seeds" -type f | wc -l)
  found=$(find "$art" -type f -newer "$marker" | sort | tr '\n' ' ')
  crashes=$(find "$art" -type f -newer "$marker" | wc -l)
  if [ "$status" != 0 ]; then
    failed=1
    [ "$crashes" = 0 ] && crashes="1?"
    echo "---- $t failed (exit $status); the end of its log:" >&2
    tail -40 "$log" >&2
  fi
  printf '%-13s %12s %10s %8s %8s  %s\n' "$t" "${execs:-?}" "${rate:-?}" "$corpus" "$crashes" "$found" | tee -a "$table"
done
if [ "$failed" = 1 ]; then
  echo "fuzz: crashes found; reproduce with: fuzz/target/x86_64-unknown-linux-gnu/release/<target> <artifact>, minimise with: cd fuzz && cargo +nightly fuzz tmin <target> <artifact>" >&2
  exit 1
fi
echo "fuzz: no crashes in $(echo $targets | wc -w) targets, $secs s each"
