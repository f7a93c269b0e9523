"""The hostile-client probe of issue 35, as a script (run by scripts/dev/hostile-edits.sh).

Every case runs on a fresh copy of one data directory (the 1M-Gaussian room, distilled once by
the new binary) under a fresh server, for the old and the new binary in turn, and prints one
table row: what each answered, its wall time, CPU seconds, peak RSS during the case (VmHWM,
reset before it) and what was left on disk. Standard library only.
"""

import http.client
import json
import os
import shutil
import signal
import statistics
import subprocess
import sys
import tarfile
import threading
import time
from collections import Counter

OLD, NEW, WORK = sys.argv[1], sys.argv[2], sys.argv[3]
CLK = os.sysconf("SC_CLK_TCK")
FIVE_XX = []  # (binary, case, body) of every 5xx


class Server:
    def __init__(self, binary, data, args=()):
        self.data = data
        self.log = open(data + ".log", "w")
        self.p = subprocess.Popen(
            [binary, "serve", "--addr", "127.0.0.1:0", "--data", data, *args],
            stdout=subprocess.PIPE,
            stderr=self.log,
            text=True,
            env={**os.environ, "RUST_LOG": "warn"},
        )
        for line in self.p.stdout:
            if line.startswith("listening on "):
                self.host, self.port = line.split("//")[1].strip().split(":")
                break
        threading.Thread(target=lambda: [None for _ in self.p.stdout], daemon=True).start()
        self.pid = self.p.pid

    def req(self, method, path, body=None, headers=None, timeout=900):
        headers = dict(headers or {})
        if isinstance(body, (dict, list)):
            body = json.dumps(body).encode()
            headers.setdefault("content-type", "application/json")
        c = http.client.HTTPConnection(self.host, int(self.port), timeout=timeout)
        try:
            c.request(method, path, body=body, headers=headers)
            r = c.getresponse()
            data = r.read()
            return r.status, dict(r.getheaders()), data
        except (OSError, http.client.HTTPException):
            return 0, {}, b""  # cut by the client's own timeout
        finally:
            c.close()

    def json(self, method, path, body=None):
        s, _, b = self.req(method, path, body)
        return s, (json.loads(b) if b[:1] in (b"{", b"[") else None)

    def cpu_s(self):
        f = open(f"/proc/{self.pid}/stat").read().rsplit(")", 1)[1].split()
        return (int(f[11]) + int(f[12])) / CLK

    def status_kib(self, key):
        for line in open(f"/proc/{self.pid}/status"):
            if line.startswith(key + ":"):
                return int(line.split()[1])
        return 0

    def reset_peak(self):
        with open(f"/proc/{self.pid}/clear_refs", "w") as f:
            f.write("5")

    def busy_threads(self):
        n = 0
        for t in os.listdir(f"/proc/{self.pid}/task"):
            try:
                st = open(f"/proc/{self.pid}/task/{t}/stat").read().rsplit(")", 1)[1].split()[0]
            except OSError:
                continue
            n += st == "R"
        return n

    def settle(self, quiet_s=1.5, limit_s=300):
        """Waits until the process has used no CPU for quiet_s (its work is done)."""
        deadline = time.time() + limit_s
        last, since = self.cpu_s(), time.time()
        while time.time() < deadline:
            time.sleep(0.25)
            now = self.cpu_s()
            if now - last > 0.05:
                last, since = now, time.time()
            elif time.time() - since >= quiet_s:
                return
        print(f"  (still busy after {limit_s} s)", file=sys.stderr)

    def stop(self):
        self.p.send_signal(signal.SIGTERM)
        try:
            self.p.wait(30)
        except subprocess.TimeoutExpired:
            self.p.kill()
            self.p.wait()
        self.log.close()


def staging_left(data):
    files = []
    for root, _, names in os.walk(os.path.join(data, "staging")):
        files += [os.path.join(root, n) for n in names]
    return len(files), sum(os.path.getsize(f) for f in files if os.path.exists(f))


def template():
    """The room, uploaded to the new binary and distilled once: its data directory."""
    tpl = os.path.join(WORK, "template")
    marker = os.path.join(WORK, "scene-id")
    if os.path.exists(marker):
        return tpl, open(marker).read().strip()
    shutil.rmtree(tpl, ignore_errors=True)
    archive = os.path.join(WORK, "room.tar")
    if not os.path.exists(archive):
        with tarfile.open(archive, "w") as t:
            room = os.path.join(WORK, "room")
            for name in os.listdir(room):
                if name not in ("gt", "images"):
                    t.add(os.path.join(room, name), arcname="scene/" + name)
    s = Server(NEW, tpl)
    print("hostile-edits: uploading and distilling the room (minutes, once)", file=sys.stderr)
    with open(archive, "rb") as f:
        status, _, body = s.req("POST", "/scenes?name=room", f.read(), {"content-type": "application/x-tar"})
    assert status == 202, (status, body)
    sid = json.loads(body)["id"]
    while True:
        _, rec = s.json("GET", f"/scenes/{sid}")
        if rec["status"] == "ready":
            break
        assert rec["status"] in ("queued", "running"), rec
        time.sleep(2)
    s.stop()
    open(marker, "w").write(sid)
    return tpl, sid


TPL, SID = template()


class Case:
    """A fresh copy of the data and a server of `binary` for one case; samples busy threads."""

    def __init__(self, binary, name, args=()):
        self.name = name
        self.tag = "old" if binary == OLD else "new"
        self.data = os.path.join(WORK, f"run-{self.tag}")
        shutil.rmtree(self.data, ignore_errors=True)
        shutil.copytree(TPL, self.data, symlinks=True)
        self.s = Server(binary, self.data, args)
        # Load the scene's field before measuring (a plain select).
        self.s.req("GET", f"/scenes/{SID}/select?q=chair&indices=false")
        self.max_busy = 0
        self._stop = False

    def __enter__(self):
        self.s.reset_peak()
        self.cpu0 = self.s.cpu_s()
        self.t0 = time.time()
        self.sampler = threading.Thread(target=self._sample, daemon=True)
        self.sampler.start()
        return self

    def _sample(self):
        while not self._stop:
            try:
                self.max_busy = max(self.max_busy, self.s.busy_threads())
            except OSError:
                return
            time.sleep(0.02)

    def figures(self):
        return {
            "wall_s": time.time() - self.t0,
            "cpu_s": self.s.cpu_s() - self.cpu0,
            "peak_mib": self.s.status_kib("VmHWM") / 1024,
            "rss_mib": self.s.status_kib("VmRSS") / 1024,
            "busy": self.max_busy,
        }

    def __exit__(self, *exc):
        self._stop = True
        self.s.stop()
        shutil.rmtree(self.data, ignore_errors=True)


def record(case, status, body):
    if status >= 500:
        FIVE_XX.append((case.tag, case.name, body.decode("utf-8", "replace")))


def parallel(n, fn):
    out = [None] * n

    def run(i):
        out[i] = fn(i)

    ts = [threading.Thread(target=run, args=(i,)) for i in range(n)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    return out


def codes(statuses):
    """Status codes with their counts; 0 (the client cut the request) as "cut"."""
    c = Counter(statuses)
    name = lambda k: "cut" if k == 0 else str(k)
    return " ".join(f"{name(k)}×{v}" if v > 1 else name(k) for k, v in sorted(c.items()))


def camera(s):
    _, v = s.json("GET", f"/scenes/{SID}/cameras")
    return [c["name"] for c in v["cameras"]]


def edit(s, selection, ops=None, store=True):
    body = {"selection": selection, "ops": ops or [{"op": "remove"}], "store": store}
    return s.req("POST", f"/scenes/{SID}/edits", body)


def kept(s, selection):
    status, _, body = edit(s, selection)
    assert status == 201, (status, body[:300])
    return json.loads(body)["id"]


# --- the cases: each takes the binary, returns (what it answered, figures) -------------------


def c1_abandoned(b):
    with Case(b, "abandoned") as c:
        body = {"selection": {"clusters": [1]}, "ops": [{"op": "recolor", "color": "#ff0000"}]}
        st = parallel(12, lambda i: c.s.req("POST", f"/scenes/{SID}/edits", body, timeout=0.2)[0])
        c.s.settle()
        f = c.figures()
        n, size = staging_left(c.data)
        return f"{codes(st)}; {f['busy']} threads busy at most; staging left {n} files ({size / 1e6:.0f} MB)", f


def c2_big_selection(b):
    with Case(b, "16 MB selection") as c:
        # "1," eight million times: 16 MB, under the 16 MiB body limit.
        body = json.dumps(
            {"selection": {"indices": [1] * 8_000_000}, "ops": [{"op": "remove"}], "store": True},
            separators=(",", ":"),
        ).encode()
        st = []
        for _ in range(8):
            status, _, out = c.s.req("POST", f"/scenes/{SID}/edits", body, {"content-type": "application/json"})
            record(c, status, out)
            st.append(status)
        _, _, listing = c.s.req("GET", f"/scenes/{SID}/edits")
        sizes = [
            os.path.getsize(os.path.join(root, "edit.json"))
            for root, _, names in os.walk(os.path.join(c.data, "scenes", SID, "edits"))
            if "edit.json" in names
        ]
        f = c.figures()
        return (
            f"{codes(st)}; edit.json {max(sizes or [0]) / 1e6:.3f} MB, list {len(listing) / 1e6:.3f} MB, RSS after {f['rss_mib']:.0f} MiB",
            f,
        )


def c3_overlay_pngs(b):
    with Case(b, "32 overlay PNGs") as c:
        eid = kept(c.s, {"clusters": [1]})
        cam = camera(c.s)[0]
        path = f"/scenes/{SID}/edits/{eid}/select?q=chair&format=png&overlay=true&camera={cam}"
        c.s.reset_peak()
        res = parallel(32, lambda i: c.s.req("GET", path))
        for status, _, body in res:
            record(c, status, body)
        f = c.figures()
        return f"{codes([r[0] for r in res])}", f


def c4_tiny_dilation(b):
    with Case(b, "tiny dilation") as c:
        status, _, body = edit(c.s, {"indices": list(range(0, 4000, 2)), "dilate": 1e-30}, store=False)
        record(c, status, body)
        f = c.figures()
        return f"{status}", f


def c5_non_finite(b):
    with Case(b, "non-finite edit") as c:
        far = {"op": "translate", "offset": [3e38, 0, 0]}
        status, _, body = edit(c.s, {"clusters": [1]}, [far, far])
        out = [str(status)]
        if status == 201:
            eid = json.loads(body)["id"]
            cam = camera(c.s)[0]
            for p in ["splat", f"render?camera={cam}", f"select?q=chair&format=png&camera={cam}", "export?as=selection&q=chair"]:
                s2, _, b2 = c.s.req("GET", f"/scenes/{SID}/edits/{eid}/{p}")
                record(c, s2, b2)
                out.append(f"{p.split('?')[0]} {s2}")
        f = c.figures()
        return ", then ".join(out), f


def c6_delete_races(b):
    """DELETE of an edit while its first .splat or overlay PNG runs (8 each), then of the
    scene while its first .splat runs and kept edits are written (3 servers)."""
    reads, deletes, left = [], [], 0
    with Case(b, "DELETE races") as c:
        cam = camera(c.s)[0]
        for kind in ["splat", f"select?q=chair&format=png&camera={cam}"]:
            for _ in range(8):
                eid = kept(c.s, {"clusters": [1]})
                box = {}
                t = threading.Thread(target=lambda: box.update(r=c.s.req("GET", f"/scenes/{SID}/edits/{eid}/{kind}")))
                t.start()
                time.sleep(0.05)
                deletes.append(c.s.req("DELETE", f"/scenes/{SID}/edits/{eid}")[0])
                t.join()
                record(c, box["r"][0], box["r"][2])
                reads.append(box["r"][0])
        f = c.figures()
    for _ in range(3):
        with Case(b, "DELETE races") as c:
            ts = []
            box = []
            ts.append(threading.Thread(target=lambda: box.append(c.s.req("GET", f"/scenes/{SID}/splat"))))
            for _ in range(3):
                ts.append(threading.Thread(target=lambda: box.append(edit(c.s, {"clusters": [2]}))))
            for t in ts:
                t.start()
            time.sleep(0.1)
            deletes.append(c.s.req("DELETE", f"/scenes/{SID}")[0])
            for t in ts:
                t.join()
            for status, _, body in box:
                record(c, status, body)
                reads.append(status)
            c.s.settle()
            left += os.path.exists(os.path.join(c.data, "scenes", SID))
    return f"reads/writes {codes(reads)}; DELETE {codes(deletes)}; scene folder left {left} of 3", f


def c8_segment(b):
    with Case(b, "65 534 classes") as c:
        classes = [f"class {i}" for i in range(65534)]
        res = parallel(8, lambda i: c.s.req("POST", f"/scenes/{SID}/segment", {"classes": classes}))
        f = c.figures()
        return codes([r[0] for r in res]), f


def c9_budget(b):
    with Case(b, "8 edits rendered", ["--resident-budget", str(300 << 20)]) as c:
        cam = camera(c.s)[0]
        st = []
        for k in range(8):
            eid = kept(c.s, {"clusters": [k + 1]})
            st.append(c.s.req("GET", f"/scenes/{SID}/edits/{eid}/render?camera={cam}")[0])
        _, _, m = c.s.req("GET", "/metrics")
        metric = {l.split()[0]: l.split()[1] for l in m.decode().splitlines() if l and not l.startswith("#")}
        f = c.figures()
        rb = float(metric.get("lightsplat_resident_bytes", 0)) / 2**20
        ev = metric.get("lightsplat_field_evictions_total", "?")
        return f"{codes(st)}; resident_bytes {rb:.0f} MiB (budget 300), evictions {ev}, RSS after {f['rss_mib']:.0f} MiB", f


def c11_to_14_validation(b):
    with Case(b, "validation") as c:
        out = []
        for q in ["delta=NaN&mode=multi", "dilate=NaN", "dilate=inf"]:
            out.append(f"export {q.split('&')[0]}: {c.s.req('GET', f'/scenes/{SID}/export?as=selection&q=chair&{q}')[0]}")
        for name, raw in [
            ("remove+factor", '{"selection":{"clusters":[1]},"ops":[{"op":"remove","factor":2}]}'),
            ("dup keys", '{"selection":{"clusters":[1],"clusters":[2]},"ops":[{"op":"remove"}]}'),
        ]:
            out.append(f"{name}: {c.s.req('POST', f'/scenes/{SID}/edits', raw.encode(), {'content-type': 'application/json'})[0]}")
        size = int(c.s.req("HEAD", f"/scenes/{SID}/ply")[1].get("content-length", "0"))
        out.append(f"Range -{size + 100}: {c.s.req('GET', f'/scenes/{SID}/ply', headers={'range': f'bytes=-{size + 100}'})[0]}")
        out.append(f"If-Range garbage: {c.s.req('GET', f'/scenes/{SID}/ply', headers={'range': 'bytes=0-9', 'if-range': 'garbage'})[0]}")
        out.append(f"embedding 1e38: {c.s.req('POST', f'/scenes/{SID}/select', {'embedding': [1e38] * 512})[0]}")
        return "; ".join(out), c.figures()


def c15_health_under_load(b):
    with Case(b, "32 whole-scene + /healthz") as c:
        cams = camera(c.s)
        eid = kept(c.s, {"clusters": [1]})
        paths = (
            [f"/scenes/{SID}/render?camera={cams[i % len(cams)]}" for i in range(12)]
            + [f"/scenes/{SID}/edits/{eid}/select?q=chair&format=png&overlay=true&camera={cams[i % len(cams)]}" for i in range(12)]
            + [f"/scenes/{SID}/export?as=labels&classes=chair,table" for _ in range(8)]
        )
        lat, done = [], threading.Event()

        def probe():
            while not done.is_set():
                t = time.time()
                c.s.req("GET", "/healthz", timeout=60)
                lat.append((time.time() - t) * 1000)
                time.sleep(0.05)

        c.s.reset_peak()
        p = threading.Thread(target=probe)
        p.start()
        res = parallel(32, lambda i: c.s.req("GET", paths[i]))
        done.set()
        p.join()
        for status, _, body in res:
            record(c, status, body)
        f = c.figures()
        lat.sort()
        q = statistics.quantiles(lat, n=100) if len(lat) > 1 else lat * 99
        return (
            f"{codes([r[0] for r in res])}; /healthz p50 {q[49]:.1f} ms, p99 {q[98]:.1f} ms, max {lat[-1]:.1f} ms ({len(lat)} probes)",
            f,
        )


CASES = [
    ("1 abandoned edits ×12 (curl -m0.2)", c1_abandoned),
    ("2 kept edits of a 16 MB index list ×8", c2_big_selection),
    ("3 32 overlay PNGs of a new kept edit", c3_overlay_pngs),
    ("4 2 000 indices, dilate 1e-30", c4_tiny_dilation),
    ("5 translate 3e38 twice, stored", c5_non_finite),
    ("6/10 DELETE racing reads and kept-edit writes", c6_delete_races),
    ("8 segment with 65 534 classes ×8", c8_segment),
    ("9 8 kept edits rendered, --resident-budget 300 MiB", c9_budget),
    ("11–14 numbers, fields, ranges, embedding", c11_to_14_validation),
    ("32 whole-scene requests + /healthz", c15_health_under_load),
]

only = os.environ.get("HOSTILE_CASES")
print(f"old: {OLD}\nnew: {NEW}\nscene: the 1M-Gaussian room ({SID})\n")
print("| case | binary | answers | wall s | CPU s | peak RSS MiB |")
print("|---|---|---|---|---|---|")
for name, fn in CASES:
    if only and name.split()[0] not in only.split(","):
        continue
    for b in (OLD, NEW):
        what, f = fn(b)
        tag = "old" if b == OLD else "new"
        print(f"| {name} | {tag} | {what} | {f['wall_s']:.1f} | {f['cpu_s']:.1f} | {f['peak_mib']:.0f} |", flush=True)
paths = [x for x in FIVE_XX if WORK in x[2] or "/scenes/" in x[2]]
print(f"\n5xx answers: old {sum(x[0] == 'old' for x in FIVE_XX)}, new {sum(x[0] == 'new' for x in FIVE_XX)}; "
      f"naming a server path: old {sum(x[0] == 'old' for x in paths)}, new {sum(x[0] == 'new' for x in paths)}")
for tag, case, body in FIVE_XX[:6]:
    print(f"  {tag} {case}: {body[:200]}")
