#!/usr/bin/env python3
"""Writes the committed seed corpus, fuzz/corpus/<target>/seed-*: a few small valid (and a few
nearly valid) inputs per target. Standard library only. Re-run after a format change:
    python3 fuzz/make_seeds.py
The fuzzer adds its own finds beside these (scripts/dev/fuzz.sh keeps those out of git unless they
are crashes turned regression seeds: crash-*)."""
import io, json, os, struct, tarfile, zipfile, gzip

HERE = os.path.dirname(os.path.abspath(__file__))
CORPUS = os.path.join(HERE, "corpus")


def put(target, name, data):
    d = os.path.join(CORPUS, target)
    os.makedirs(d, exist_ok=True)
    if isinstance(data, str):
        data = data.encode()
    with open(os.path.join(d, "seed-" + name), "wb") as f:
        f.write(data)


# ---- PLY -----------------------------------------------------------------------------------
def ply(n, deg=0, fmt="binary_little_endian", normals=False, prefix=None, faces=False, ty="float"):
    props = ["x", "y", "z"] + (["nx", "ny", "nz"] if normals else [])
    props += ["f_dc_0", "f_dc_1", "f_dc_2"]
    props += [f"f_rest_{i}" for i in range(3 * ((deg + 1) ** 2 - 1))]
    props += ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    head = [f"ply", f"format {fmt} 1.0", "comment seed"]
    if prefix:
        head += [f"element extra {prefix}", "property uchar tag"]
    head += [f"element vertex {n}"] + [f"property {ty} {p}" for p in props]
    if faces:
        head += ["element face 1", "property list uchar int vertex_indices"]
    head += ["end_header"]
    body = bytearray(b"\x07" * (prefix or 0))
    rows = []
    for i in range(n):
        row = []
        for p in props:
            v = {"x": i * 0.5, "y": -i, "z": 1.0, "opacity": 0.3, "rot_0": 1.0}.get(p, 0.01 * i)
            if p.startswith("scale"):
                v = -2.0
            row.append(v)
        rows.append(row)
    code = {"float": "<f", "double": "<d", "uchar": "<B"}[ty]
    for row in rows:
        for v in row:
            body += struct.pack(code, v if ty != "uchar" else int(abs(v)) % 256)
    text = "\n".join(head) + "\n"
    if fmt == "ascii":
        return text + "".join(" ".join(repr(v) for v in r) + "\n" for r in rows)
    if faces:
        body += struct.pack("<Biii", 3, 0, 1, 2)
    return text.encode() + bytes(body)


for t in ["ply_header", "ply_body"]:
    put(t, "deg0-2.ply", ply(2))
    put(t, "deg1-3.ply", ply(3, deg=1))
    put(t, "deg3-1-normals.ply", ply(1, deg=3, normals=True))
    put(t, "ascii.ply", ply(2, fmt="ascii"))
    put(t, "prefix-element.ply", ply(2, prefix=3))
    put(t, "faces-after.ply", ply(3, faces=True))
    put(t, "double.ply", ply(2, ty="double"))
    put(t, "empty.ply", ply(0))
put("ply_header", "huge-count.ply", ply(0).replace(b"vertex 0", b"vertex 4000000000"))


# ---- npy -----------------------------------------------------------------------------------
def npy(descr, shape, data, version=1, fortran=False):
    shp = "(" + "".join(f"{d}, " if len(shape) == 1 else f"{d}," for d in shape).rstrip(",") + ")"
    if len(shape) > 1:
        shp = "(" + ", ".join(str(d) for d in shape) + ")"
    h = f"{{'descr': '{descr}', 'fortran_order': {fortran}, 'shape': {shp}, }}"
    pre = 10 if version == 1 else 12
    pad = (-(pre + len(h) + 1)) % 64
    h = (h + " " * pad + "\n").encode()
    if version == 1:
        head = b"\x93NUMPY\x01\x00" + struct.pack("<H", len(h))
    else:
        head = b"\x93NUMPY" + bytes([version, 0]) + struct.pack("<I", len(h))
    return head + h + data


put("npy", "f4-2x3.npy", npy("<f4", (2, 3), struct.pack("<6f", *range(6))))
put("npy", "f8-3.npy", npy("<f8", (3,), struct.pack("<3d", 1.5, -2.0, 0.25)))
put("npy", "i2-4.npy", npy("<i2", (4,), struct.pack("<4h", 1, -1, 300, 0)))
put("npy", "i4-2x2.npy", npy("<i4", (2, 2), struct.pack("<4i", 0, 1, 2, 3)))
put("npy", "i8-2.npy", npy("<i8", (2,), struct.pack("<2q", 7, -7)))
put("npy", "v2-f4-empty.npy", npy("<f4", (0, 512), b"", version=2))
put("npy", "v3-i4-scalar.npy", npy("<i4", (), struct.pack("<i", 5), version=3))
put("npy", "u1-2.npy", npy("|u1", (2,), b"\x01\x02"))
put("npy", "fortran.npy", npy("<f4", (1, 2), struct.pack("<2f", 1, 2), fortran=True))


# ---- cameras.json --------------------------------------------------------------------------
cam = {"id": 0, "img_name": "frame_00001", "width": 160, "height": 120,
       "position": [1.726938105150859, 0.00861120882632553, 1.383166001264866],
       "rotation": [[-0.12799089771328934, 0.5378706733273684, -0.8332547442870696],
                    [0.9917753425562396, 0.0694134521991481, -0.10753344852300738],
                    [0.0, -0.8401648120625858, -0.5423311613505535]],
       "fy": 125.57484616939922, "fx": 125.57484616939922}
cam2 = dict(cam, id=1, img_name="frame_00002.png", position=[0.0, 0.0, 3.0],
            rotation=[[1, 0, 0], [0, 1, 0], [0, 0, 1]])
put("cameras_json", "two.json", json.dumps([cam, cam2]))
put("cameras_json", "one-no-id.json", json.dumps([{k: v for k, v in cam.items() if k != "id"}]))
put("cameras_json", "empty.json", "[]")


# ---- COLMAP --------------------------------------------------------------------------------
cams_txt = ("# Camera list with one line of data per camera:\n"
            "1 PINHOLE 160 120 125.57 125.57 80.0 60.0\n"
            "2 SIMPLE_RADIAL 64 48 50.0 32.0 24.0 0.01\n"
            "3 SIMPLE_PINHOLE 32 24 20.0 16.0 12.0\n")
imgs_txt = ("# Image list with two lines of data per image:\n"
            "1 0.3158 0.5798 0.6594 -0.3592 0.2124 0.2326 2.1900 1 frame_00001.png\n"
            "10.0 20.0 -1 30.5 40.5 7\n"
            "2 1 0 0 0 0 0 3 2 frame 00002.jpg\n"
            "\n"
            "3 0.5 0.5 0.5 0.5 1 2 3 3 sub/frame_00003.png\n"
            "\n")
put("colmap_text", "model.txt", cams_txt + "\0" + imgs_txt)
put("colmap_text", "one.txt", "1 PINHOLE 8 6 5 5 4 3\n\0" "1 1 0 0 0 0 0 0 1 a.png\n\n")


def cams_bin(rows):
    b = struct.pack("<Q", len(rows))
    for cid, model, w, h, params in rows:
        b += struct.pack("<iiQQ", cid, model, w, h) + struct.pack(f"<{len(params)}d", *params)
    return b


def imgs_bin(rows):
    b = struct.pack("<Q", len(rows))
    for iid, q, t, cid, name, pts in rows:
        b += struct.pack("<i4d3di", iid, *q, *t, cid) + name.encode() + b"\0"
        b += struct.pack("<Q", len(pts))
        for x, y, p in pts:
            b += struct.pack("<ddq", x, y, p)
    return b


def colmap_bin(c, i):
    return struct.pack("<H", len(c)) + c + i


cb = cams_bin([(1, 1, 160, 120, [125.5, 125.5, 80, 60]), (2, 0, 32, 24, [20, 16, 12]),
               (3, 2, 64, 48, [50, 32, 24, 0.01])])
ib = imgs_bin([(1, (1, 0, 0, 0), (0, 0, 3), 1, "frame_00001.png", [(1.0, 2.0, -1), (3, 4, 5)]),
               (2, (0.5, 0.5, 0.5, 0.5), (1, 2, 3), 2, "frame_00002.png", []),
               (3, (0.3, 0.5, 0.6, -0.3), (0.2, 0.2, 2.1), 3, "dir/frame_00003.jpg", [])])
put("colmap_bin", "model.bin", colmap_bin(cb, ib))
put("colmap_bin", "one.bin", colmap_bin(cams_bin([(1, 1, 8, 6, [5, 5, 4, 3])]),
                                        imgs_bin([(1, (1, 0, 0, 0), (0, 0, 0), 1, "a.png", [])])))
put("colmap_bin", "opencv.bin", colmap_bin(cams_bin([(1, 4, 8, 6, [5, 5, 4, 3])]), imgs_bin([])))


# ---- labelme -------------------------------------------------------------------------------
def label(objects, w=40, h=30, name="frame_00053.jpg"):
    return json.dumps({"info": {"name": name, "width": w, "height": h}, "objects": objects})


put("labelme", "two-categories.json", label([
    {"category": "old camera", "bbox": [1, 2, 10, 12], "segmentation": [[1, 2], [10, 2], [10, 12], [1, 12]]},
    {"category": "old camera", "segmentation": [[20.7, 3.2], [30, 9], [25, 20]]},
    {"category": "mug", "segmentation": [[[0, 0], [39, 29], [0, 29]], [[35, 1], [38, 1]]]},
    {"category": "empty", "segmentation": []},
]))
put("labelme", "clipped.json", label([
    {"category": "big", "segmentation": [[-100, -100], [500, 10], [20, 900]]},
    {"category": "point", "segmentation": [[5, 5]]},
], w=16, h=12))
put("labelme", "float-size.json", label([], w=986.0, h=728.0))


# ---- archives ------------------------------------------------------------------------------
files = {"scene/cameras.json": json.dumps([cam2]).encode(), "scene/point_cloud.ply": ply(1),
         "scene/sparse/0/cameras.txt": b"1 PINHOLE 8 6 5 5 4 3\n"}


def tar_bytes(fmt=tarfile.USTAR_FORMAT, long_name=False, gz=False):
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w", format=fmt) as t:
        d = tarfile.TarInfo("scene/")
        d.type = tarfile.DIRTYPE
        d.mode = 0o755
        t.addfile(d)
        items = dict(files)
        if long_name:
            items["scene/" + "n" * 120 + "/deep.txt"] = b"long"
        for name, data in items.items():
            ti = tarfile.TarInfo(name)
            ti.size = len(data)
            ti.mode = 0o644
            ti.mtime = 0
            t.addfile(ti, io.BytesIO(data))
    raw = buf.getvalue()
    return gzip.compress(raw, mtime=0) if gz else raw


put("archive", "plain.tar", tar_bytes())
put("archive", "scene.tar.gz", tar_bytes(gz=True))
put("archive", "gnu-longname.tar", tar_bytes(fmt=tarfile.GNU_FORMAT, long_name=True))
put("archive", "pax-longname.tar.gz", tar_bytes(fmt=tarfile.PAX_FORMAT, long_name=True, gz=True))
for method, tag in [(zipfile.ZIP_STORED, "stored"), (zipfile.ZIP_DEFLATED, "deflated")]:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=method) as z:
        z.writestr(zipfile.ZipInfo("scene/", date_time=(2020, 1, 1, 0, 0, 0)), b"")
        for name, data in files.items():
            z.writestr(zipfile.ZipInfo(name, date_time=(2020, 1, 1, 0, 0, 0)), data, compress_type=method)
    put("archive", f"scene-{tag}.zip", buf.getvalue())


# ---- HTTP ----------------------------------------------------------------------------------
for i, q in enumerate([
    "name=my%20scene&preset=scannet&noise=50",
    "thresholds=auto&iou=0.5&feat=0.8&level=2",
    "contrib=0.04&name=kitchen+table",
    "q=red+mug&mode=multi&delta=0.05&format=png&indices=false&camera=frame_00001&overlay=true",
    "q=chair&model=clip-vit-b16&strict=true",
    "camera=frame_00002",
    "as=labels&classes=chair,table,%20mug&model=m",
    "as=selection&q=lamp&mode=multi&delta=0.1&dilate=0.02",
    "as=colours&clusters=3,7,65535",
    "",
]):
    put("http_query", f"{i:02}.txt", q)
for i, b in enumerate([
    {"text": "red mug", "mode": "multi", "delta": 0.05, "format": "json", "indices": True},
    {"embedding": [0.1, -0.2, 0.3], "camera": "frame_00001", "overlay": True},
    {"classes": ["chair", "table"], "format": "u16", "model": "m", "strict": False},
    {"embeddings": [[0.1, 0.2], [0.3, 0.4]]},
    {"selection": {"text": "mug", "mode": "top1", "dilate": 0.01},
     "ops": [{"op": "remove"}, {"op": "opacity", "factor": 0.5}], "store": True},
    {"selection": {"clusters": [1, 2, 3]}, "ops": [{"op": "recolor", "color": "#ff8800"}]},
    {"selection": {"indices": [0, 5, 9]}, "ops": [{"op": "translate", "offset": [1, 0, 0]}]},
    {"as": "labels", "classes": ["chair"]},
    {"as": "selection", "selection": {"embedding": [1.0, 0.0], "mode": "multi", "delta": 0.2}},
]):
    put("http_json", f"{i:02}.json", json.dumps(b))

# ---- Authorization header and path ids ------------------------------------------------------
for i, h in enumerate([
    "Bearer fuzz-key-0123", "bearer fuzz-key-0123", "BEARER   fuzz-key-0123  ", "  Bearer fuzz-key-0123",
    "Bearer fuzz-key-012", "Bearer fuzz-key-01234", "Basic dXNlcjpwYXNz", "Bearer", "Bearer ",
    "Bearer\tfuzz-key-0123", "Token fuzz-key-0123", "", "Bearer fuzz-key-0123\x7f", "Bearer f\xfcz",
]):
    put("http_auth", f"{i:02}.txt", h.encode("latin-1"))
for i, p in enumerate([
    "abc123", "abc123/e1", "a" * 64, "a" * 65, "..", "../etc", "abc/..", "abc/../x", "a.b", "a b",
    "", "/", "abc/", "x-y-z/e-1", "\u00e9t\u00e9", "abc\x00def", "%2e%2e", "abc/e1/e2",
]):
    put("path_ids", f"{i:02}.txt", p)
