#!/usr/bin/env bash
# API conformance: schemathesis (PyPI, pinned) against the running server's own /openapi.yaml.
# Every documented status code, content type, header and response schema must hold, and no
# request may get a 5xx. Two servers, each on a free loopback port with a temporary data
# directory:
#   1. open: `serve --demo` (the ready scene `demo`), plus a tiny synthetic scene uploaded
#      through POST /scenes (the victim of DELETE /scenes/{id}) and two stored edits of `demo`
#      (one to read, one for DELETE /scenes/{id}/edits/{eid}). Path parameters take the real
#      ids (and `camera` a real camera) most of the time, random strings otherwise, so both the
#      ready scene's answers and the 404s are checked. Phases: examples, coverage, fuzzing,
#      stateful.
#   2. keyed: the same with --api-key-file; schemathesis sends the key, and the auth checks
#      (a request without or with a wrong key must get a 401) run too. Fewer examples.
# Prints schemathesis's summary of each and exits non-zero on any failure.
#
#   bash scripts/dev/api-conformance.sh          # after cargo build --release
#
# Environment:
#   LIGHTSPLAT_CACHE       cache root (default: $HOME/.cache/lightsplat); the venv is
#                          $LIGHTSPLAT_CACHE/schemathesis-venv
#   SCHEMATHESIS_VENV      the venv's folder instead
#   SCHEMATHESIS_VERSION   override the pinned version (scripts/setup/fetch-schemathesis.sh)
#   REQUIRE_SCHEMATHESIS   1: a schemathesis that cannot be installed is a failure, not a skip
#   API_CONFORMANCE_EXAMPLES  max examples per operation of the open run (default 20; keyed: 1/4)
#   API_CONFORMANCE_SEED   schemathesis's seed (default: random; printed in its summary)
#   LIGHTSPLAT_BIN         the binary (default: target/release/lightsplat)
set -euo pipefail
cd "$(dirname "$0")/../.."
CACHE_ROOT="${LIGHTSPLAT_CACHE:-$HOME/.cache/lightsplat}"
EXAMPLES="${API_CONFORMANCE_EXAMPLES:-20}"
BIN="${LIGHTSPLAT_BIN:-target/release/lightsplat}"
venv="${SCHEMATHESIS_VENV:-$CACHE_ROOT/schemathesis-venv}"
st="$venv/bin/schemathesis"
py="$venv/bin/python"
say() { echo "api-conformance: $*" >&2; }

skip_or_fail() {
  if [ "${REQUIRE_SCHEMATHESIS:-0}" = 1 ]; then
    say "FAIL: $1 (REQUIRE_SCHEMATHESIS=1)"
    exit 1
  fi
  echo "SKIP: api-conformance: $1 (REQUIRE_SCHEMATHESIS=1 makes this a failure)"
  exit 0
}

# ---- The venv (scripts/setup.sh --test makes it; here, on first use, when it is not there).
if ! SCHEMATHESIS_VENV=$venv bash scripts/setup/fetch-schemathesis.sh >/dev/null; then
  skip_or_fail "no schemathesis venv, and it could not be made (scripts/setup/fetch-schemathesis.sh said why above)"
fi
say "$("$st" --version)"
[ -x "$BIN" ] || { say "no $BIN: run cargo build --release first"; exit 1; }

work=$(mktemp -d)
pids=()
cleanup() {
  for p in "${pids[@]}"; do
    kill "$p" 2>/dev/null || true
    wait "$p" 2>/dev/null || true
  done
  if [ -n "${API_CONFORMANCE_REPORT_DIR:-}" ]; then
    mkdir -p "$API_CONFORMANCE_REPORT_DIR"
    cp "$work"/*.har "$work"/*.xml "$work"/*-st.txt "$work"/*.log "$API_CONFORMANCE_REPORT_DIR"/ 2>/dev/null || true
  fi
  rm -rf "$work"
}
trap cleanup EXIT

# Starts `serve --demo` with the given extra options; sets $base to its URL.
start_server() {
  local name=$1
  shift
  "$BIN" serve --demo --addr 127.0.0.1:0 --data "$work/$name-data" --workers 1 "$@" \
    >"$work/$name.out" 2>"$work/$name.log" &
  pids+=("$!")
  base=""
  for _ in $(seq 1 300); do
    base=$(sed -n 's/^listening on \(http:[^ ]*\).*/\1/p' "$work/$name.out" | head -1)
    [ -n "$base" ] && return 0
    kill -0 "$!" 2>/dev/null || break
    sleep 0.1
  done
  say "the $name server did not start:"
  cat "$work/$name.log" >&2
  exit 1
}

# Waits for the demo scene, uploads the tiny scene, stores two edits; prints the ids as
# `victim_scene edit victim_edit camera...` (the helper speaks HTTP with the venv's Python).
prepare() {
  "$py" - "$1" "$work/tiny.tgz" "${2:-}" <<'EOF'
import json, sys, time, urllib.request
base, archive, key = sys.argv[1], sys.argv[2], sys.argv[3]
def call(method, path, body=None, ctype="application/json"):
    req = urllib.request.Request(base + path, data=body, method=method)
    if body is not None:
        req.add_header("Content-Type", ctype)
    if key:
        req.add_header("Authorization", "Bearer " + key)
    with urllib.request.urlopen(req, timeout=120) as r:
        return json.loads(r.read() or b"null")
def ready(scene):
    for _ in range(600):
        s = call("GET", f"/scenes/{scene}")
        if s["status"] == "ready":
            return
        if s["status"] in ("failed", "canceled"):
            sys.exit(f"scene {scene} is {s['status']}: {s.get('error')}")
        time.sleep(0.2)
    sys.exit(f"scene {scene} did not become ready")
ready("demo")
with open(archive, "rb") as f:
    victim = call("POST", "/scenes?name=victim", f.read(), "application/gzip")["id"]
ready(victim)
edit = {"selection": {"text": "cup", "mode": "multi"},
        "ops": [{"op": "recolor", "color": "#ffd000"}, {"op": "rotate", "axis": [0, 0, 1], "degrees": 30}],
        "store": True}
eid = call("POST", "/scenes/demo/edits", json.dumps(edit).encode())["id"]
victim_eid = call("POST", "/scenes/demo/edits", json.dumps(edit).encode())["id"]
cameras = [c["name"] for c in call("GET", "/scenes/demo/cameras")["cameras"]][:3]
print(victim, eid, victim_eid, *cameras)
EOF
}

# The config: real ids for path parameters most of the time (per operation for the DELETEs,
# whose targets are the victims), real camera names for `camera`.
write_config() {
  local out=$1 victim=$2 eid=$3 victim_eid=$4
  shift 4
  local cams="" c
  for c in "$@"; do cams+="\"$c\", "; done
  cat >"$out" <<EOF
[dictionaries.scene]
values = ["demo"]
[dictionaries.edit]
values = ["$eid"]
[dictionaries.victim-scene]
values = ["$victim"]
[dictionaries.victim-edit]
values = ["$victim_eid"]
[dictionaries.camera]
values = [${cams%, }]

[parameters]
"path.id" = { dictionary = "scene", probability = 0.9 }
"path.eid" = { dictionary = "edit", probability = 0.9 }
"query.camera" = { dictionary = "camera", probability = 0.8 }

[[operations]]
include-name = "DELETE /scenes/{id}"
parameters = { "path.id" = { dictionary = "victim-scene", probability = 0.8 } }

[[operations]]
include-name = "DELETE /scenes/{id}/edits/{eid}"
parameters = { "path.eid" = { dictionary = "victim-edit", probability = 0.8 } }
EOF
}

say "packing a tiny synthetic scene to upload"
"$BIN" synth --preset tiny --no-images --quiet "$work/tiny"
tar -C "$work/tiny" -czf "$work/tiny.tgz" cameras.json language_features point_cloud.ply

checks=not_a_server_error,status_code_conformance,content_type_conformance,response_schema_conformance,response_headers_conformance,unsupported_method,allow_header_conformance
seed=()
[ -n "${API_CONFORMANCE_SEED:-}" ] && seed=(--seed "$API_CONFORMANCE_SEED")
status=0
# Runs one schemathesis pass: NAME EXAMPLES PHASES CHECKS [schemathesis options...]
run_pass() {
  local name=$1 n=$2 phases=$3 pass_checks=$4
  shift 4
  local t0 rc=0
  t0=$(date +%s)
  # One worker: with two, Hypothesis's lambda descriptions parse source in threads at once,
  # and CPython 3.11's ast.parse then fails now and then ("AST constructor recursion depth
  # mismatch"), a runtime error of the tool, not of the API.
  say "schemathesis run ($name): $base/openapi.yaml, --max-examples $n, phases $phases"
  # From the temporary folder: schemathesis keeps a .schemathesis/ cache in its working directory.
  (cd "$work" && "$st" --config-file "$work/$name.toml" run "$base/openapi.yaml" \
    --checks "$pass_checks" --phases "$phases" --max-examples "$n" "${seed[@]}" \
    --workers 1 --request-timeout 60 --no-color --generation-database none \
    --report junit,har --report-junit-path "$work/$name-junit.xml" \
    --report-har-path "$work/$name.har" "$@" \
    >"$work/$name-st.txt" 2>&1) || rc=$?
  # The summary (and the failures above it, if any).
  if [ "$rc" = 0 ]; then
    if grep -q "=== WARNINGS ===" "$work/$name-st.txt"; then
      sed -n '/=== WARNINGS ===/,$p' "$work/$name-st.txt"
    else
      sed -n '/=== SUMMARY ===/,$p' "$work/$name-st.txt"
    fi
  else
    sed -n '/=== FAILURES ===/,$p' "$work/$name-st.txt"
    [ -s "$work/$name-st.txt" ] && ! grep -q "=== SUMMARY ===" "$work/$name-st.txt" && tail -40 "$work/$name-st.txt"
    if grep -qi "panicked\|internal error" "$work/$name.log"; then
      say "server log ($name):"
      grep -i "panicked\|internal error" "$work/$name.log" | head -20
    fi
  fi
  # What the server answered, from the HAR: requests by status, and the operations that never
  # got a 2xx (their success path went unchecked).
  [ -f "$work/$name.har" ] && "$py" - "$work/$name.har" <<'EOF' || true
import collections, json, sys, urllib.parse
entries = json.load(open(sys.argv[1]))["log"]["entries"]
by_status, ops, ok = collections.Counter(), set(), set()
for e in entries:
    parts = urllib.parse.urlsplit(e["request"]["url"]).path.split("/")
    # /scenes/{id}[/edits/{eid}]/...: the template, to group by operation.
    if len(parts) > 2 and parts[1] == "scenes":
        parts[2] = "{id}"
        if len(parts) > 4 and parts[3] == "edits":
            parts[4] = "{eid}"
    op = e["request"]["method"] + " " + "/".join(parts)
    code = e["response"]["status"]
    by_status[code] += 1
    if code == 405:  # unsupported_method's probes of undocumented methods
        continue
    ops.add(op)
    if 200 <= code < 300:
        ok.add(op)
print("api-conformance: %d requests; by status: %s" % (len(entries), ", ".join(f"{k}: {v}" for k, v in sorted(by_status.items()))))
print("api-conformance: %d of %d operations (by path template) got a 2xx; none: %s" % (len(ok), len(ops), ", ".join(sorted(ops - ok)) or "-"))
EOF
  say "$name: schemathesis exited $rc in $(($(date +%s) - t0)) s"
  [ "$rc" = 0 ] || status=1
}

# ---- 1. The open server.
t_all=$(date +%s)
start_server open
read -r -a ids <<<"$(prepare "$base")"
write_config "$work/open.toml" "${ids[@]}"
run_pass open "$EXAMPLES" examples,coverage,fuzzing,stateful "$checks" \
  --generation-with-security-parameters false

# ---- 2. The keyed server: the key is sent; the auth checks send none or a wrong one.
key="conformance-$(od -An -N8 -tx1 /dev/urandom | tr -d ' \n')"
printf '%s\n' "$key" >"$work/key"
start_server keyed --api-key-file "$work/key"
read -r -a ids <<<"$(prepare "$base" "$key")"
write_config "$work/keyed.toml" "${ids[@]}"
run_pass keyed "$(((EXAMPLES + 3) / 4))" examples,coverage,fuzzing \
  "$checks,ignored_auth,missing_required_header" -H "Authorization: Bearer $key"

say "total $(($(date +%s) - t_all)) s (servers, uploads, both passes)"
if [ "$status" != 0 ]; then
  say "FAILED (reproduce: the curl lines above; seed in each summary)"
fi
exit "$status"
