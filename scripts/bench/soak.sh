#!/usr/bin/env bash
# Soak run of the query server (not a test; bounded, loopback only): for MINUTES, concurrent
# selects on the demo scene, uploads of a small scene, deletes, hostile uploads (traversal,
# garbage, truncation, a gzip bomb), and every KILL_EVERY seconds a kill -9 of the server and a
# restart on the same data directory. At the end the server is restarted once more and every
# scene that was acknowledged (202) and not deleted must still be there. Prints requests,
# errors (a 5xx, or an answer other than the one expected), acknowledged scenes lost (must be
# 0) and the server's RSS over time; exits 1 if anything was lost or errored.
#   scripts/bench/soak.sh [MINUTES] [KILL_EVERY_S]     (defaults: 2 minutes, a kill every 20 s)
set -euo pipefail
cd "$(dirname "$0")/../.."
minutes=${1:-2}
kill_every=${2:-20}
cargo build --release --quiet --bin lightsplat
work=$(mktemp -d)
trap 'pkill -9 -f "$work/data" 2>/dev/null || true; rm -rf "$work"' EXIT
target/release/lightsplat synth "$work/small" --preset tiny --gaussians 3000 --views 4 --size 64x48 --no-images -q
tar czf "$work/small.tgz" -C "$work" small
python3 - "$work" "$minutes" "$kill_every" <<'PY'
import http.client, io, json, os, random, signal, socket, subprocess, sys, tarfile, threading, time, gzip

work, minutes, kill_every = sys.argv[1], float(sys.argv[2]), float(sys.argv[3])
data = os.path.join(work, "data")
with socket.socket() as s:
    s.bind(("127.0.0.1", 0)); port = s.getsockname()[1]
binary = os.path.abspath("target/release/lightsplat")
state = {"proc": None, "restarting": False}
lock = threading.Lock()
counts = {"requests": 0, "errors": 0, "refused_while_restarting": 0, "restarts": 0,
          "uploads_acknowledged": 0, "deletes": 0, "hostile_refused": 0, "selects": 0}
problems = []
acknowledged, deleted = set(), set()

def start():
    log = open(os.path.join(work, "server.log"), "ab")
    p = subprocess.Popen([binary, "serve", "--demo", "--addr", f"127.0.0.1:{port}", "--data", data,
                          "--queue", "64"], stdout=subprocess.DEVNULL, stderr=log)
    deadline = time.time() + 120
    while time.time() < deadline:
        try:
            c = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
            c.request("GET", "/healthz"); c.getresponse().read()
            return p
        except OSError:
            time.sleep(0.1)
    sys.exit("soak: the server did not start (see server.log)")

def request(method, path, body=None, headers=None):
    c = http.client.HTTPConnection("127.0.0.1", port, timeout=60)
    c.request(method, path, body=body, headers=headers or {})
    r = c.getresponse()
    return r.status, r.read()

def failed(what):
    # A failure while the server is being killed and restarted is the kill, not the server.
    with lock:
        if state["restarting"]:
            counts["refused_while_restarting"] += 1
        else:
            counts["errors"] += 1; problems.append(what)

def call(method, path, expect, body=None, headers=None, what=""):
    with lock:
        counts["requests"] += 1
    try:
        status, payload = request(method, path, body, headers)
    except OSError as e:
        failed(f"{what}: {e!r}")
        return None, None
    if status >= 500 or status not in expect:
        failed(f"{what}: {status} {payload[:200]!r}")
    return status, payload

small = open(os.path.join(work, "small.tgz"), "rb").read()
def hostile_archives():
    def tar_of(name, payload=b"x", kind=tarfile.REGTYPE):
        b = io.BytesIO()
        with tarfile.open(fileobj=b, mode="w:gz") as t:
            ti = tarfile.TarInfo(name); ti.size = len(payload); ti.type = kind
            t.addfile(ti, io.BytesIO(payload))
        return b.getvalue()
    bomb = io.BytesIO()
    with tarfile.open(fileobj=bomb, mode="w:gz") as t:
        ti = tarfile.TarInfo("scene/zeros"); ti.size = 64 << 20
        t.addfile(ti, io.BytesIO(bytes(64 << 20)))
    return [tar_of("../escape"), tar_of("/abs"), b"not an archive at all", small[: len(small) // 2],
            bomb.getvalue(), tar_of("scene/link", kind=tarfile.SYMTYPE)]
hostile = hostile_archives()
gz = {"Content-Type": "application/gzip"}
stop_at = time.time() + minutes * 60

def selector():
    words = ["sofa", "chair", "red apple", "lamp", "table"]
    while time.time() < stop_at:
        q = random.choice(words).replace(" ", "%20")
        fmt = random.choice(["json", "bitmask", "indices"])
        status, _ = call("GET", f"/scenes/demo/select?q={q}&format={fmt}", {200, 409}, what="select")
        if status == 200:
            with lock: counts["selects"] += 1

def uploader():
    while time.time() < stop_at:
        status, payload = call("POST", "/scenes?name=soak&noise=2", {202, 429}, small, gz, "upload")
        if status == 202:
            with lock:
                acknowledged.add(json.loads(payload)["id"]); counts["uploads_acknowledged"] += 1
        time.sleep(0.5)

def deleter():
    while time.time() < stop_at:
        time.sleep(3)
        with lock:
            live = sorted(acknowledged - deleted)
        if len(live) > 3:
            victim = random.choice(live)
            status, _ = call("DELETE", f"/scenes/{victim}", {204, 200, 404}, what="delete")
            if status in (200, 204):
                with lock: deleted.add(victim); counts["deletes"] += 1

def attacker():
    while time.time() < stop_at:
        body = random.choice(hostile)
        status, _ = call("POST", "/scenes", {400, 413, 415, 429}, body, gz, "hostile upload")
        if status in (400, 413, 415):
            with lock: counts["hostile_refused"] += 1
        time.sleep(0.2)

rss = []
def sampler():
    started = time.time()
    while time.time() < stop_at:
        p = state["proc"]
        try:
            with open(f"/proc/{p.pid}/status") as f:
                kb = next(int(l.split()[1]) for l in f if l.startswith("VmRSS"))
            rss.append((time.time() - started, kb / 1024))
        except (OSError, StopIteration):
            pass
        time.sleep(5)

state["proc"] = start()
threads = [threading.Thread(target=t, daemon=True) for t in
           [selector, selector, selector, uploader, deleter, attacker, sampler]]
for t in threads: t.start()
next_kill = time.time() + kill_every
while time.time() < stop_at:
    time.sleep(0.5)
    if time.time() >= next_kill and time.time() < stop_at - 5:
        with lock: state["restarting"] = True
        state["proc"].send_signal(signal.SIGKILL); state["proc"].wait()
        state["proc"] = start()
        # Connections opened before the kill may still fail for a moment.
        time.sleep(1)
        with lock: state["restarting"] = False; counts["restarts"] += 1
        next_kill = time.time() + kill_every
for t in threads: t.join(timeout=90)
state["proc"].send_signal(signal.SIGKILL); state["proc"].wait()
state["proc"] = start()
lost = []
for sid in sorted(acknowledged - deleted):
    status, _ = request("GET", f"/scenes/{sid}")
    if status != 200:
        lost.append((sid, status))
state["proc"].send_signal(signal.SIGTERM); state["proc"].wait(timeout=60)
print(f"soak: {minutes:g} min, kill -9 every {kill_every:g} s, {os.cpu_count()} cores")
for k, v in counts.items():
    print(f"  {k:<26} {v}")
print(f"  {'acknowledged_still_there':<26} {len(acknowledged - deleted) - len(lost)}")
print(f"  {'acknowledged_lost':<26} {len(lost)} {lost[:5] if lost else ''}")
if rss:
    print("  server RSS, MiB:", ", ".join(f"{t:.0f}s {m:.0f}" for t, m in rss[:: max(1, len(rss) // 12)]))
for p in problems[:10]:
    print("  error:", p)
sys.exit(1 if lost or counts["errors"] else 0)
PY
