#!/usr/bin/env python3
"""Builds the tiny random vision models lightsplat's preprocessing tests run, and their
PyTorch references.

    pip install -r models/requirements-reference.txt
    bash scripts/setup/fetch-photos.sh                     # the chelsea photo (scikit-image's)
    python3 models/make_test_vision.py [--segment-anything DIR]

Writes
  models/test-sam/{encoder.onnx,decoder.onnx,sam.json}   export_sam.py --random --tiny (seed 0)
  models/test-sam/reference/*.npy + README.md             a real photo through SAM's predictor
  models/test-image-encoder/{model.onnx,encoder.json}     export_openclip.py --tower image --tiny
  models/test-image-encoder/reference/*.npy               a batch of 3 crops and encode_image's output

Both models have random weights (fixed seeds) and know nothing: they pin down the computation
(ONNX Runtime in Rust against PyTorch here), not any quality. Each reference file is listed,
with dtype, shape and origin, in the reference/README.md this script writes.

`--segment-anything DIR` imports segment_anything from DIR (LangSplat's fork exported there);
the fork's modeling, predictor and ResizeLongestSide are upstream's, so the installed
segment-anything 1.0 gives the same bytes.
"""
import argparse
import json
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import export_openclip  # noqa: E402
import export_sam  # noqa: E402

CACHE = os.environ.get("LIGHTSPLAT_CACHE", os.path.expanduser("~/.cache/lightsplat"))
# Prompts: points of the fork's generator's first-layer 32x32 grid (build_point_grid(32) scaled
# by the image's width and height), one foreground point each, as _process_batch sends them.
GRID_POINTS = (0, 500, 1000)
# A downscale case for ResizeLongestSide (PIL bilinear with its antialiasing support): a
# 1500x40 gradient with noise becomes 1024x27 (non-integer scale 0.6827).
DOWNSCALE_SHAPE = (1500, 40)
# The full [3,3,256,256] float32 logits are 2.4 MB; every 4th row and column keeps the tight
# check over the whole mask at 1/16 of the size.
MASK_STRIDE = 4
IMAGE_CROPS = ((0, 0, 300, 300), (100, 150, 200, 120), (30, 260, 64, 190))  # y, x, h, w


def parse_args():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--photo", default=os.path.join(CACHE, "photos", "chelsea.png"))
    ap.add_argument("--segment-anything", metavar="DIR", help="import segment_anything from DIR")
    ap.add_argument("--sam-out", default=os.path.join(HERE, "test-sam"))
    ap.add_argument("--image-out", default=os.path.join(HERE, "test-image-encoder"))
    return ap.parse_args()


def save(folder, name, array, rows, what):
    np.save(os.path.join(folder, name), array, allow_pickle=False)
    rows.append((name, str(array.dtype), "[%s]" % ",".join(str(d) for d in array.shape), what))


def read_rgb(path, cv2):
    bgr = cv2.imread(path, cv2.IMREAD_COLOR)  # as LangSplat reads its images
    if bgr is None:
        sys.exit("make_test_vision: cannot read %s (bash scripts/setup/fetch-photos.sh)" % path)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def make_sam(args, torch, sa, cv2):
    out = args.sam_out
    ref = os.path.join(out, "reference")
    os.makedirs(ref, exist_ok=True)
    build_args = argparse.Namespace(tiny=True, random=True, seed=0, model_type="vit_b", checkpoint=None)
    sam = export_sam.build_sam(build_args, sa, torch)
    enc_path, dec_path = export_sam.export(sam, out, torch)
    export_sam.write_sam_json(out, "lightsplat-test-sam", sam, "random weights (seed 0), tiny architecture "
                              "(models/make_test_vision.py); knows nothing")
    diffs = export_sam.check(sam, sa, torch, enc_path, dec_path)

    rows = []
    rgb = read_rgb(args.photo, cv2)
    predictor = sa.SamPredictor(sam)
    resized = predictor.transform.apply_image(rgb)
    save(ref, "image_resized.npy", resized, rows,
         "chelsea.png (%dx%d, read with cv2, BGR->RGB) through ResizeLongestSide(1024).apply_image "
         "(PIL bilinear resize to get_preprocess_shape)" % (rgb.shape[1], rgb.shape[0]))
    predictor.set_image(rgb)
    # The encoder input is Sam.preprocess(resized): exactly this float32 arithmetic, zero padded.
    x = torch.as_tensor(resized).permute(2, 0, 1).contiguous()[None]
    want_input = sam.preprocess(x).numpy()
    mean = np.array(export_sam.PIXEL_MEAN, dtype=np.float32)[:, None, None]
    std = np.array(export_sam.PIXEL_STD, dtype=np.float32)[:, None, None]
    formula = np.zeros_like(want_input)
    h, w = resized.shape[:2]
    formula[0, :, :h, :w] = (resized.transpose(2, 0, 1).astype(np.float32) - mean) / std
    assert np.array_equal(formula, want_input), "Sam.preprocess is not (x - mean) / std in float32"
    embeddings = predictor.features
    save(ref, "image_embeddings.npy", embeddings.numpy(), rows,
         "PyTorch sam.image_encoder(Sam.preprocess(image_resized)) (SamPredictor.set_image)")

    # The prompts exactly as the fork's _process_batch builds them (float64 coordinates in the
    # 1024 frame, int labels), then SAM's padding point appended for the ONNX decoder.
    grid = sa.utils.amg.build_point_grid(32)
    points = grid[list(GRID_POINTS)] * np.array(rgb.shape[1::-1])[None]
    transformed = predictor.transform.apply_coords(points, rgb.shape[:2])
    in_points = torch.as_tensor(transformed)
    in_labels = torch.ones(in_points.shape[0], dtype=torch.int)
    _, iou, low_res = predictor.predict_torch(
        in_points[:, None, :], in_labels[:, None], multimask_output=True, return_logits=True
    )
    b = len(GRID_POINTS)
    coords = np.zeros((b, 2, 2), dtype=np.float32)
    coords[:, 0] = transformed
    labels = np.array([[1.0, -1.0]] * b, dtype=np.float32)
    save(ref, "points_image.npy", points.astype(np.float64), rows,
         "the prompts' points in the photo's own pixels (x, y): build_point_grid(32)[%s] * (W, H)"
         % ",".join(map(str, GRID_POINTS)))
    save(ref, "point_coords.npy", coords, rows,
         "decoder input: apply_coords(points_image) to the 1024 frame (float64 there, float32 here), "
         "then SAM's padding point (0, 0)")
    save(ref, "point_labels.npy", labels, rows, "decoder input: 1 for the point, -1 for the padding")
    save(ref, "iou_predictions.npy", iou.numpy(), rows,
         "PyTorch SamPredictor.predict_torch(points, labels=1, multimask_output=True, return_logits=True)")
    save(ref, "low_res_masks_stride4.npy", low_res.numpy()[:, :, ::MASK_STRIDE, ::MASK_STRIDE].copy(), rows,
         "the same call's low_res_masks (logits) at every %dth row and column: low_res[:, :, ::%d, ::%d]"
         % (MASK_STRIDE, MASK_STRIDE, MASK_STRIDE))

    # Prompts of a foreground and a background point (label 0), as SamPredictor.predict takes them.
    two = np.array([[[300.0, 200.0], [700.0, 500.0]], [[40.5, 600.25], [1000.0, 10.0]]])
    two_labels = np.array([[1, 0], [1, 0]])
    _, iou2, low2 = predictor.predict_torch(
        torch.as_tensor(two, dtype=torch.float), torch.as_tensor(two_labels), multimask_output=True,
        return_logits=True)
    coords2 = np.concatenate([two, np.zeros((2, 1, 2))], axis=1).astype(np.float32)
    labels2 = np.concatenate([two_labels, -np.ones((2, 1))], axis=1).astype(np.float32)
    save(ref, "point_coords_2pt.npy", coords2, rows,
         "decoder input: 2 prompts of a foreground and a background point (1024 frame) + padding")
    save(ref, "point_labels_2pt.npy", labels2, rows, "decoder input: 1, 0, -1")
    save(ref, "iou_predictions_2pt.npy", iou2.numpy(), rows, "PyTorch predict_torch on those (float32 coordinates)")
    save(ref, "low_res_masks_2pt_stride4.npy", low2.numpy()[:, :, ::MASK_STRIDE, ::MASK_STRIDE].copy(), rows,
         "its low_res_masks at every %dth row and column" % MASK_STRIDE)

    # ResizeLongestSide on a downscale (LangSplat's 1080-high images shrink to 1024 long side).
    rng = np.random.default_rng(7)
    hh, ww = DOWNSCALE_SHAPE
    ramp = np.linspace(0, 200, hh)[:, None, None] + np.linspace(0, 40, ww)[None, :, None]
    small = np.clip(ramp + rng.integers(0, 56, (hh, ww, 3)), 0, 255).astype(np.uint8)
    save(ref, "resize_down_input.npy", small, rows, "a synthetic %dx%d RGB image (gradient + noise)" % (ww, hh))
    save(ref, "resize_down_output.npy", predictor.transform.apply_image(small), rows,
         "ResizeLongestSide(1024).apply_image(resize_down_input)")

    import onnxruntime as ort

    sess = ort.InferenceSession(enc_path, providers=["CPUExecutionProvider"])
    got_emb = sess.run(None, {"image": want_input})[0]
    emb_diff = float(np.abs(got_emb - embeddings.numpy()).max())
    sess = ort.InferenceSession(dec_path, providers=["CPUExecutionProvider"])
    got_iou, got_masks = sess.run(
        None, {"image_embeddings": embeddings.numpy(), "point_coords": coords, "point_labels": labels}
    )
    got_iou2, got_masks2 = sess.run(
        None, {"image_embeddings": embeddings.numpy(), "point_coords": coords2, "point_labels": labels2}
    )
    iou_diff = max(float(np.abs(got_iou - iou.numpy()).max()), float(np.abs(got_iou2 - iou2.numpy()).max()))
    mask_diff = max(float(np.abs(got_masks - low_res.numpy()).max()), float(np.abs(got_masks2 - low2.numpy()).max()))
    stats = (
        "onnxruntime %s vs PyTorch on these files: image_embeddings max |diff| %.2e (max |value| %.2f), "
        "iou_predictions %.2e, low_res_masks %.2e (max |value| %.2f)"
        % (ort.__version__, emb_diff, float(np.abs(embeddings.numpy()).max()), iou_diff, mask_diff,
           float(np.abs(low_res.numpy()).max()))
    )
    print("test-sam: " + stats)
    print("test-sam: iou_predictions %s; mask areas (logit > 0 of 65536) %s" % (
        np.round(iou.numpy(), 3).tolist(), (low_res.numpy() > 0).sum(axis=(2, 3)).tolist()))
    write_readme(ref, "test-sam", rows, stats, diffs, sam_notes())


def sam_notes():
    return [
        "The encoder input is not stored (float32 [1,3,1024,1024] is 12.6 MB): it is "
        "`(image_resized - pixel_mean) / pixel_std` per channel in float32 (HWC -> CHW), zero-padded "
        "bottom/right to 1024x1024; the generator asserts this equals `Sam.preprocess` bit for bit.",
        "pixel_mean = [123.675, 116.28, 103.53], pixel_std = [58.395, 57.12, 57.375] (sam.json).",
        "The fork sends float64 coordinates (torch.as_tensor of apply_coords' output) that its prompt "
        "encoder casts to float32 after the +0.5 shift and /1024; the ONNX decoder takes float32 "
        "coordinates, so its positional encoding can differ in the last bit.",
        "Decoding `point_coords`/`point_labels` (and the `_2pt` pair) with `image_embeddings.npy` "
        "through decoder.onnx reproduces iou_predictions and the strided low_res_masks (compare "
        "`out[:, :, ::4, ::4]`); encoding the input above through encoder.onnx reproduces "
        "image_embeddings.npy.",
        "Logits reach |value| ~100 with these weights (their last layers are scaled so stability "
        "scores are not all 0): compare masks with a tolerance relative to max |value|.",
        "Suggested tolerances for ONNX Runtime against these files (10-100x what was measured, "
        "below): image_embeddings 1e-4 absolute, iou_predictions 1e-5 absolute, low_res_masks "
        "1e-5 x max |value| (about 1.2e-3 absolute).",
    ]


def write_readme(folder, title, rows, stats, export_diffs, notes):
    lines = [
        "# %s reference" % title,
        "",
        "Written by `models/make_test_vision.py` (PyTorch on CPU, versions in "
        "`models/requirements-reference.txt`); all arrays are .npy (little-endian, C order). "
        "The model has random weights: these pin the computation, not quality.",
        "",
        "| file | dtype | shape | what |",
        "| --- | --- | --- | --- |",
    ]
    lines += ["| `%s` | %s | %s | %s |" % r for r in rows]
    lines += ["", "Notes:", ""] + ["- " + n for n in notes]
    lines += ["", "Measured when written: " + stats + "."]
    if export_diffs:
        lines += [
            "The export check (random inputs): "
            + ", ".join("%s %.2e" % (k, v) for k, v in export_diffs.items())
            + " max |diff|."
        ]
    with open(os.path.join(folder, "README.md"), "w") as f:
        f.write("\n".join(lines) + "\n")


def make_image_encoder(args, torch, open_clip, cv2):
    out = args.image_out
    ref = os.path.join(out, "reference")
    os.makedirs(ref, exist_ok=True)
    path = os.path.join(out, "model.onnx")
    sidecar = os.path.join(out, "encoder.json")
    if os.path.exists(sidecar):
        os.remove(sidecar)  # written fresh, not merged into a previous run's
    torch.manual_seed(0)
    model = open_clip.create_model(
        "ViT-B-16",
        pretrained=None,
        device="cpu",
        embed_dim=512,
        text_cfg=dict(context_length=77, vocab_size=49408, width=64, heads=2, layers=2),
        vision_cfg=export_openclip.TINY_VISION,
    ).eval()
    if hasattr(torch.backends, "mha") and hasattr(torch.backends.mha, "set_fastpath_enabled"):
        torch.backends.mha.set_fastpath_enabled(False)
    export_args = argparse.Namespace(model="ViT-B-16", opset=17, no_check=False)
    export_openclip.export_image_tower(model, path, "lightsplat-test-image-encoder", None, export_args, torch)
    with open(sidecar) as f:
        meta = json.load(f)
    meta["source"] = "random weights (seed 0), OpenCLIP ViT-B-16 code with a tiny vision tower %s; knows nothing" % (
        json.dumps(export_openclip.TINY_VISION))
    with open(sidecar, "w") as f:
        json.dump(meta, f, indent=2)
        f.write("\n")

    # Three crops of the photo, resized to 224 (cv2 INTER_LINEAR, as LangSplat does), /255 and
    # CLIP-normalised; rounded to float16 so the stored file is small *and* exact: both PyTorch
    # and the Rust test run the float32 cast of these float16 values.
    rgb = read_rgb(args.photo, cv2)
    mean = np.array(export_openclip.CLIP_MEAN, dtype=np.float32)[:, None, None]
    std = np.array(export_openclip.CLIP_STD, dtype=np.float32)[:, None, None]
    batch = []
    for y, x, h, w in IMAGE_CROPS:
        crop = cv2.resize(rgb[y : y + h, x : x + w], (224, 224), interpolation=cv2.INTER_LINEAR)
        batch.append((crop.transpose(2, 0, 1).astype(np.float32) / 255.0 - mean) / std)
    pixels16 = np.stack(batch).astype(np.float16)
    pixels = pixels16.astype(np.float32)
    with torch.no_grad():
        want = model.encode_image(torch.from_numpy(pixels), normalize=False).numpy()
    rows = []
    save(ref, "pixel_values.npy", pixels16, rows,
         "3 crops (y,x,h,w) %s of chelsea.png, cv2.resize 224 INTER_LINEAR, /255, CLIP mean/std, "
         "rounded to float16: feed their float32 cast" % (list(IMAGE_CROPS),))
    save(ref, "image_embeds.npy", want, rows, "PyTorch model.encode_image(pixel_values as float32), not normalised")
    import onnxruntime as ort

    got = ort.InferenceSession(path, providers=["CPUExecutionProvider"]).run(None, {"pixel_values": pixels})[0]
    stats = "onnxruntime %s vs PyTorch on these files: image_embeds max |diff| %.2e (max |value| %.2f)" % (
        ort.__version__, float(np.abs(got - want).max()), float(np.abs(want).max()))
    print("test-image-encoder: " + stats)
    notes = [
        "model.onnx: input `pixel_values` float32 [batch,3,224,224] (CLIP-normalised), output "
        "`image_embeds` float32 [batch,512], not L2-normalised; batch is dynamic.",
        "CLIP mean = %s, std = %s (encoder.json's image_tower)." % (export_openclip.CLIP_MEAN, export_openclip.CLIP_STD),
        "Suggested tolerance for ONNX Runtime against image_embeds.npy: 1e-4 absolute (measured below).",
    ]
    write_readme(ref, "test-image-encoder", rows, stats, None, notes)


def main():
    args = parse_args()
    try:
        import cv2
        import open_clip
        import torch
    except ImportError as e:
        sys.exit("make_test_vision: needs torch, open_clip_torch, opencv (requirements-reference.txt): %s" % e)
    torch.set_num_threads(1)  # the same reductions every run, so the same bytes
    sa = export_sam.import_segment_anything(args.segment_anything)
    print("make_test_vision: segment_anything from %s" % os.path.dirname(sa.__file__))
    import segment_anything.utils.amg  # noqa: F401  (build_point_grid)

    make_sam(args, torch, sa, cv2)
    make_image_encoder(args, torch, open_clip, cv2)


if __name__ == "__main__":
    main()
