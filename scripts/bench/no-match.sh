#!/usr/bin/env bash
# The "no match" rates (docs/cli.md "No match"): on synthetic benchmark scenes, how often a real
# class query is wrongly answered "no match" and how often a nonsense query is rightly answered
# so. Each field is queried through the CLI (`lightsplat select --always-select --format json`:
# the real pipeline, which reports its margin ratio `match_score`) with
#   - the scene's own class names (gt/objects.json): a "no match" here is false;
#   - the benchmark's other class names absent from the scene (reported, not tuned on);
#   - the phrases of scripts/bench/nonsense-queries.txt: a "no match" here is true.
#   scripts/bench/no-match.sh [--tune] FIELD:SCENE...
# Prints one line per field and the totals at the binary's threshold (NO_MATCH_RATIO); --tune also
# sweeps the threshold (steps of 0.05) over all the fields given and prints the one with the best
# balanced accuracy (ties to the lower), which is how NO_MATCH_RATIO was chosen on the tuning seed
# (seed 100 of both presets, 40 views, the default method's fields). LIGHTSPLAT_BIN: the binary (default: target/release/lightsplat, built).
set -euo pipefail
caller=$PWD
cd "$(dirname "$0")/../.."
tune=0
if [ "${1:-}" = "--tune" ]; then
  tune=1
  shift
fi
[ $# -gt 0 ] || { sed -n '2,13p' "$0"; exit 2; }
if [ -n "${LIGHTSPLAT_BIN:-}" ]; then
  bin=$LIGHTSPLAT_BIN
else
  cargo build --release --quiet
  bin=target/release/lightsplat
fi
rows=$(mktemp)
trap 'rm -f "$rows"' EXIT
vocabulary="apple,green apple,cup,book,bottle,bowl,keyboard,monitor,teddy bear,camera,floor,wall,door,table,chair,sofa,cabinet,lamp,potted plant"
for pair in "$@"; do
  field=${pair%%:*}
  scene=${pair#*:}
  # Paths are the caller's, not the repository's.
  case $field in /*) ;; *) field=$caller/$field ;; esac
  case $scene in /*) ;; *) scene=$caller/$scene ;; esac
  present=$(python3 -c 'import json,sys; print("\n".join(sorted({o["class"] for o in json.load(open(sys.argv[1]))["objects"]})))' "$scene/gt/objects.json")
  while IFS= read -r text; do
    z=$("$bin" -q select "$field" --text "$text" --always-select --format json 2>/dev/null |
      python3 -c 'import json,sys; d=json.load(sys.stdin); print(d["match_score"], d["match"])')
    printf '%s\t%s\t%s\t%s\n' "$field" present "$text" "$z" >>"$rows"
  done <<<"$present"
  IFS=, read -ra names <<<"$vocabulary"
  for text in "${names[@]}"; do
    grep -qxF "$text" <<<"$present" && continue
    z=$("$bin" -q select "$field" --text "$text" --always-select --format json 2>/dev/null |
      python3 -c 'import json,sys; d=json.load(sys.stdin); print(d["match_score"], d["match"])')
    printf '%s\t%s\t%s\t%s\n' "$field" absent "$text" "$z" >>"$rows"
  done
  while IFS= read -r text; do
    [ -n "$text" ] || continue
    z=$("$bin" -q select "$field" --text "$text" --always-select --format json 2>/dev/null |
      python3 -c 'import json,sys; d=json.load(sys.stdin); print(d["match_score"], d["match"])')
    printf '%s\t%s\t%s\t%s\n' "$field" nonsense "$text" "$z" >>"$rows"
  done <scripts/bench/nonsense-queries.txt
done
python3 - "$rows" "$tune" <<'PY'
import sys, collections
rows = [l.rstrip("\n").split("\t") for l in open(sys.argv[1])]
tune = sys.argv[2] == "1"
data = collections.defaultdict(lambda: collections.defaultdict(list))
for field, kind, text, result in rows:
    z, matched = result.split()
    data[field][kind].append((text, None if z == "None" else float(z), matched == "True"))
def rate(items, want_match):
    # share answered as wanted; an unjudged field answers every query as matched
    return sum(m == want_match for _, _, m in items), len(items)
def line(name, kinds):
    p = rate(kinds["present"], False)
    a = rate(kinds["absent"], False)
    n = rate(kinds["nonsense"], False)
    pct = lambda x: f"{100 * x[0] / x[1]:.1f} % ({x[0]}/{x[1]})" if x[1] else "-"
    print(f"{name}: false no-match on class queries {pct(p)}; true no-match on nonsense {pct(n)}; "
          f"no-match on absent classes {pct(a)}")
total = collections.defaultdict(list)
for field, kinds in data.items():
    line(field.rsplit("/", 2)[-1] if "/" in field else field, kinds)
    for k, v in kinds.items():
        total[k].extend(v)
line("all fields", total)
if tune:
    # How NO_MATCH_RATIO was chosen: the threshold (steps of 0.05) with the best balanced accuracy
    # (the mean of the two rates) over the fields given, ties to the lower (fewer real queries
    # refused).
    print("threshold  false no-match  true no-match")
    best = None
    for step in range(0, 61):
        t = round(1.0 + 0.05 * step, 2)
        ok_p = [z is None or z >= t for _, z, _ in total["present"]]
        ok_n = [z is not None and z < t for _, z, _ in total["nonsense"]]
        fnm = 1 - sum(ok_p) / len(ok_p)
        tnm = sum(ok_n) / len(ok_n)
        if 1.5 <= t <= 2.5:
            print(f"{t:9.2f}  {100 * fnm:13.1f} %  {100 * tnm:12.1f} %")
        acc = (1 - fnm + tnm) / 2
        if best is None or acc > best[1] + 1e-12:
            best = (t, acc, fnm, tnm)
    t, acc, fnm, tnm = best
    print(f"tuned: ratio >= {t:.2f}: balanced accuracy {100 * acc:.1f} %, false no-match "
          f"{100 * fnm:.1f} %, true no-match {100 * tnm:.1f} %")
PY
