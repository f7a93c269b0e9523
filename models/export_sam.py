#!/usr/bin/env python3
"""Exports Segment Anything (SAM) to the two ONNX models lightsplat's preprocessing runs.

    pip install -r models/requirements-reference.txt      # torch, segment-anything, onnx, onnxruntime
    python3 models/export_sam.py --checkpoint sam_vit_h_4b8939.pth --model-type vit_h --out DIR
    python3 models/export_sam.py --random --model-type vit_b --out DIR   # random weights, ViT-B sized
    python3 models/export_sam.py --random --tiny --out DIR               # random weights, a few hundred kB

LangSplat's preprocess.py uses `sam_vit_h_4b8939.pth` through its segment-anything fork
(minghanqin/segment-anything-langsplat); the fork's modeling code is upstream SAM's (only the
automatic mask generator differs), so either package exports the same graphs.
`--segment-anything DIR` imports the package from DIR (e.g. an export of the fork) instead of
the installed one.

Outputs in --out:
  encoder.onnx  input `image` float32 [1,3,1024,1024]: the RGB image resized with
                ResizeLongestSide(1024), normalised with SAM's pixel mean/std and zero-padded
                bottom/right (exactly `Sam.preprocess`'s output) -> output `image_embeddings`
                float32 [1,C,64,64] (`sam.image_encoder`; C = 256 for real SAMs, 32 for --tiny)
  decoder.onnx  "lightsplat SAM decoder interface", batched multimask: inputs `image_embeddings`
                [1,C,64,64], `point_coords` float32 [B,N,2] (x, y in the 1024 input frame, i.e.
                after ResizeLongestSide.apply_coords) and `point_labels` float32 [B,N]
                (1 foreground, 0 background, -1 padding); the caller appends SAM's padding point
                (0, 0) with label -1 itself, as SamPredictor does for point-only prompts.
                Outputs `iou_predictions` float32 [B,3] and `low_res_masks` float32 [B,3,256,256]
                (logits): what `SamPredictor.predict_torch(..., multimask_output=True)` returns
                before `postprocess_masks`. B and N are dynamic; the one embedding serves all B
                prompts (SAM's mask decoder repeat_interleaves it).
  sam.json      {"name", "interface": "lightsplat", "encoder", "decoder", "masks_per_prompt": 3,
                "input_side": 1024, "embedding_dim", "pixel_mean", "pixel_std", "source", ...}

After exporting, the script runs both graphs in onnxruntime on random inputs and compares them
with PyTorch (the encoder against `sam.image_encoder`, the decoder against
`SamPredictor.predict_torch` with SAM's own padding), prints the max |diff| and fails above the
tolerance. Models over 2 GB (vit_h's encoder) are written with their weights in one external
file beside the graph (`encoder.onnx.data`), which ONNX Runtime finds on its own.
"""
import argparse
import json
import os
import sys

PIXEL_MEAN = [123.675, 116.28, 103.53]
PIXEL_STD = [58.395, 57.12, 57.375]
INPUT_SIDE = 1024
LOW_RES_SIDE = 256
CHECKPOINTS = {
    "vit_h": "sam_vit_h_4b8939.pth",
    "vit_l": "sam_vit_l_0b3195.pth",
    "vit_b": "sam_vit_b_01ec64.pth",
}
# Tolerances of the onnxruntime-vs-PyTorch check, relative to the largest |value| PyTorch
# produced (random-weight and real encoders reach very different magnitudes).
ENCODER_REL_TOL = 1e-4
DECODER_REL_TOL = 1e-4
# How much --random scales the mask hypernetworks' outputs (see make_random_usable).
RANDOM_LOGIT_GAIN = 700.0


def parse_args():
    ap = argparse.ArgumentParser(description="Export SAM's image encoder and batched multimask decoder to ONNX.")
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", help="a segment-anything checkpoint (.pth), e.g. sam_vit_h_4b8939.pth")
    src.add_argument("--random", action="store_true", help="random weights (tests the pipeline; knows nothing)")
    ap.add_argument("--model-type", default="vit_h", choices=sorted(CHECKPOINTS), help="architecture (default vit_h)")
    ap.add_argument("--tiny", action="store_true", help="with --random: a tiny SAM (embed 32, depth 2) for committed tests")
    ap.add_argument("--seed", type=int, default=0, help="seed of the random weights (default 0)")
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--name", help="name written to sam.json (default from the checkpoint or the model type)")
    ap.add_argument("--opset", type=int, default=17)
    ap.add_argument("--segment-anything", metavar="DIR", help="import segment_anything from DIR")
    ap.add_argument("--external-data", action="store_true", help="always store the weights in .onnx.data files")
    ap.add_argument("--no-check", action="store_true", help="skip the onnxruntime comparison")
    args = ap.parse_args()
    if args.tiny and not args.random:
        ap.error("--tiny builds random weights; use it with --random")
    return args


def import_segment_anything(path):
    if path:
        sys.path.insert(0, os.path.abspath(path))
    try:
        import segment_anything
    except ImportError as e:
        sys.exit("export_sam: needs segment_anything (pip install segment-anything, or --segment-anything DIR): %s" % e)
    return segment_anything


def build_tiny_sam(sa, torch):
    """A SAM with SAM's own modules and the real 1024-input / 64x64-embedding / 256-mask geometry,
    only narrow: ViT embed 32, depth 2, 1 head, window 14 with global attention at block 1,
    prompt/transformer dim 32."""
    from functools import partial

    m = sa.modeling
    dim = 32
    return m.Sam(
        image_encoder=m.ImageEncoderViT(
            depth=2,
            embed_dim=32,
            img_size=INPUT_SIDE,
            mlp_ratio=4,
            norm_layer=partial(torch.nn.LayerNorm, eps=1e-6),
            num_heads=1,
            patch_size=16,
            qkv_bias=True,
            use_rel_pos=True,
            global_attn_indexes=[1],
            window_size=14,
            out_chans=dim,
        ),
        prompt_encoder=m.PromptEncoder(
            embed_dim=dim,
            image_embedding_size=(INPUT_SIDE // 16, INPUT_SIDE // 16),
            input_image_size=(INPUT_SIDE, INPUT_SIDE),
            mask_in_chans=16,
        ),
        mask_decoder=m.MaskDecoder(
            num_multimask_outputs=3,
            transformer=m.TwoWayTransformer(depth=2, embedding_dim=dim, mlp_dim=64, num_heads=2),
            transformer_dim=dim,
            iou_head_depth=3,
            iou_head_hidden_dim=dim,
        ),
        pixel_mean=PIXEL_MEAN,
        pixel_std=PIXEL_STD,
    )


def make_random_usable(sam, torch):
    """Random weights, adjusted so LangSplat's automatic mask generator keeps some masks:
    SAM zero-initialises the absolute and relative position embeddings (made small random
    here, so the embedding depends on where things are); the IoU head's last bias is set to
    0.74, so iou_predictions spread over about 0.68-0.82 and pred_iou_thresh 0.7 keeps most
    masks, not all; the hypernetwork MLPs' last layers are scaled by RANDOM_LOGIT_GAIN so the
    mask logits reach about +-100 and stability scores (thresholds +-1) spread around 0.85
    (for the tiny SAM on a photo). The masks still mean nothing."""
    g = torch.Generator().manual_seed(1234)
    with torch.no_grad():
        enc = sam.image_encoder
        if enc.pos_embed is not None:
            enc.pos_embed.copy_(0.02 * torch.randn(enc.pos_embed.shape, generator=g))
        for name, p in enc.named_parameters():
            if "rel_pos" in name:
                p.copy_(0.1 * torch.randn(p.shape, generator=g))
        sam.mask_decoder.iou_prediction_head.layers[-1].bias.fill_(0.74)
        for mlp in sam.mask_decoder.output_hypernetworks_mlps:
            mlp.layers[-1].weight.mul_(RANDOM_LOGIT_GAIN)
            mlp.layers[-1].bias.mul_(RANDOM_LOGIT_GAIN)


def build_sam(args, sa, torch):
    torch.manual_seed(args.seed)
    if args.tiny:
        sam = build_tiny_sam(sa, torch)
    else:
        sam = sa.sam_model_registry[args.model_type](checkpoint=None)
    if args.checkpoint:
        with open(args.checkpoint, "rb") as f:
            state = torch.load(f, map_location="cpu", weights_only=True)
        sam.load_state_dict(state)
    else:
        make_random_usable(sam, torch)
    return sam.eval()


def wrappers(sam, torch):
    """The two exported modules: the encoder and the batched multimask decoder."""

    class Encoder(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.image_encoder = sam.image_encoder

        def forward(self, image):
            return self.image_encoder(image)

    class Decoder(torch.nn.Module):
        """PromptEncoder (points only, SAM's padding supplied by the caller, no box, no mask) +
        MaskDecoder.predict_masks, keeping the three multimask outputs (SAM's mask_slice 1:)."""

        def __init__(self):
            super().__init__()
            self.prompt_encoder = sam.prompt_encoder
            self.mask_decoder = sam.mask_decoder

        def embed_points(self, coords, labels):
            # PromptEncoder._embed_points without its boolean-index writes (not traceable):
            # the same sums, written as masks, as segment_anything.utils.onnx does.
            pe = self.prompt_encoder
            coords = (coords + 0.5) / INPUT_SIDE
            emb = pe.pe_layer._pe_encoding(coords)
            labels = labels.unsqueeze(-1)
            emb = emb * (labels != -1)
            emb = emb + pe.not_a_point_embed.weight * (labels == -1)
            emb = emb + pe.point_embeddings[0].weight * (labels == 0)
            emb = emb + pe.point_embeddings[1].weight * (labels == 1)
            return emb

        def forward(self, image_embeddings, point_coords, point_labels):
            sparse = self.embed_points(point_coords, point_labels)
            h, w = self.prompt_encoder.image_embedding_size
            dense = self.prompt_encoder.no_mask_embed.weight.reshape(1, -1, 1, 1).expand(sparse.shape[0], -1, h, w)
            masks, iou = self.mask_decoder.predict_masks(
                image_embeddings=image_embeddings,
                image_pe=self.prompt_encoder.get_dense_pe(),
                sparse_prompt_embeddings=sparse,
                dense_prompt_embeddings=dense,
            )
            return iou[:, 1:], masks[:, 1:]

    return Encoder().eval(), Decoder().eval()


def onnx_export(torch, module, inputs, path, input_names, output_names, dynamic_axes, opset):
    kwargs = dict(
        input_names=input_names,
        output_names=output_names,
        dynamic_axes=dynamic_axes,
        opset_version=opset,
        do_constant_folding=True,
    )
    with torch.no_grad():
        try:
            torch.onnx.export(module, inputs, path, dynamo=False, **kwargs)
        except TypeError:  # torch < 2.5 has no `dynamo` argument
            torch.onnx.export(module, inputs, path, **kwargs)


def store_weights_externally(path, always):
    """Rewrites `path` with all weights in one `<file>.data` beside it when torch stored them
    outside the graph (it does for models over protobuf's 2 GB, one file per tensor) or when
    asked to."""
    import onnx

    from onnx.external_data_helper import load_external_data_for_model

    folder = os.path.dirname(os.path.abspath(path))
    before = set(os.listdir(folder))
    model = onnx.load(path, load_external_data=False)
    # The files torch wrote, one per tensor (read before loading them clears the locations).
    loose = [
        entry.value
        for t in model.graph.initializer
        if t.data_location == onnx.TensorProto.EXTERNAL
        for entry in t.external_data
        if entry.key == "location"
    ]
    if not always and not loose:
        return
    load_external_data_for_model(model, folder)
    data = os.path.basename(path) + ".data"
    onnx.save_model(
        model, path, save_as_external_data=True, all_tensors_to_one_file=True, location=data, size_threshold=1024
    )
    for name in loose:  # the per-tensor files torch wrote
        if name != data and name in before:
            os.remove(os.path.join(folder, name))
    print("export_sam: %s keeps its weights in %s" % (os.path.basename(path), data))


def export(sam, out, torch, opset=17, external_data=False):
    """Writes encoder.onnx and decoder.onnx for `sam` into `out`; returns their paths."""
    os.makedirs(out, exist_ok=True)
    encoder, decoder = wrappers(sam, torch)
    dim = sam.prompt_encoder.embed_dim
    side = sam.prompt_encoder.image_embedding_size[0]
    enc_path = os.path.join(out, "encoder.onnx")
    dec_path = os.path.join(out, "decoder.onnx")
    onnx_export(
        torch, encoder, (torch.zeros(1, 3, INPUT_SIDE, INPUT_SIDE),), enc_path, ["image"], ["image_embeddings"], None, opset
    )
    store_weights_externally(enc_path, external_data)
    # Trace with B=2, N=3 so neither axis is specialised to 1.
    sample = (
        torch.zeros(1, dim, side, side),
        torch.tensor([[[500.0, 400.0], [10.0, 20.0], [0.0, 0.0]]] * 2),
        torch.tensor([[1.0, 0.0, -1.0]] * 2),
    )
    onnx_export(
        torch,
        decoder,
        sample,
        dec_path,
        ["image_embeddings", "point_coords", "point_labels"],
        ["iou_predictions", "low_res_masks"],
        {
            "point_coords": {0: "prompts", 1: "points"},
            "point_labels": {0: "prompts", 1: "points"},
            "iou_predictions": {0: "prompts"},
            "low_res_masks": {0: "prompts"},
        },
        opset,
    )
    store_weights_externally(dec_path, external_data)
    return enc_path, dec_path


def write_sam_json(out, name, sam, source):
    meta = {
        "name": name,
        "interface": "lightsplat",
        "encoder": "encoder.onnx",
        "decoder": "decoder.onnx",
        "masks_per_prompt": 3,
        "input_side": INPUT_SIDE,
        "embedding_dim": int(sam.prompt_encoder.embed_dim),
        "low_res_side": LOW_RES_SIDE,
        "mask_threshold": float(sam.mask_threshold),
        "pixel_mean": PIXEL_MEAN,
        "pixel_std": PIXEL_STD,
        "source": source,
        "exported_by": "models/export_sam.py",
    }
    path = os.path.join(out, "sam.json")
    with open(path, "w") as f:
        json.dump(meta, f, indent=2)
        f.write("\n")
    return path


def reference_decode(sam, sa, torch, embeddings, coords, labels):
    """PyTorch's answer for padded prompts: SamPredictor.predict_torch on the unpadded points
    (it appends the padding point itself), multimask, logits, as the fork's generator calls it."""
    predictor = sa.SamPredictor(sam)
    predictor.features = embeddings
    predictor.is_image_set = True
    predictor.input_size = (INPUT_SIDE, INPUT_SIDE)
    predictor.original_size = (INPUT_SIDE, INPUT_SIDE)
    real = coords[:, :-1]
    assert bool((labels[:, -1] == -1).all()) and bool((coords[:, -1] == 0).all()), "last point must be padding"
    _, iou, low_res = predictor.predict_torch(real, labels[:, :-1], multimask_output=True, return_logits=True)
    return iou, low_res


def max_rel(got, want):
    import numpy as np

    diff = float(np.abs(got - want).max())
    return diff, diff / max(1.0, float(np.abs(want).max()))


def check(sam, sa, torch, enc_path, dec_path, seed=0):
    """onnxruntime vs PyTorch on random inputs; returns the max |diff| of each output."""
    try:
        import onnxruntime as ort
    except ImportError:
        print("export_sam: onnxruntime not installed; skipped the comparison")
        return None
    g = torch.Generator().manual_seed(seed)
    image = torch.randn(1, 3, INPUT_SIDE, INPUT_SIDE, generator=g)
    image[:, :, 700:, :] = 0  # padded rows, as Sam.preprocess leaves them
    opts = ort.SessionOptions()
    enc = ort.InferenceSession(enc_path, opts, providers=["CPUExecutionProvider"])
    with torch.no_grad():
        want_emb = sam.image_encoder(image)
    got_emb = enc.run(None, {"image": image.numpy()})[0]
    enc_diff, enc_rel = max_rel(got_emb, want_emb.numpy())
    dec = ort.InferenceSession(dec_path, opts, providers=["CPUExecutionProvider"])
    worst = {"iou_predictions": 0.0, "low_res_masks": 0.0}
    worst_rel = 0.0
    # Several prompt counts and point counts (the trace used B=2, N=3).
    for b, n in ((1, 1), (5, 1), (64, 1), (3, 2)):
        coords = torch.rand(b, n, 2, generator=g) * INPUT_SIDE
        labels = (torch.rand(b, n, generator=g) > 0.3).float()
        coords = torch.cat([coords, torch.zeros(b, 1, 2)], dim=1)
        labels = torch.cat([labels, -torch.ones(b, 1)], dim=1)
        want_iou, want_masks = reference_decode(sam, sa, torch, want_emb, coords, labels)
        got_iou, got_masks = dec.run(
            None,
            {"image_embeddings": want_emb.numpy(), "point_coords": coords.numpy(), "point_labels": labels.numpy()},
        )
        assert got_iou.shape == (b, 3) and got_masks.shape == (b, 3, LOW_RES_SIDE, LOW_RES_SIDE), got_masks.shape
        for key, got, want in (("iou_predictions", got_iou, want_iou), ("low_res_masks", got_masks, want_masks)):
            d, r = max_rel(got, want.numpy())
            worst[key] = max(worst[key], d)
            worst_rel = max(worst_rel, r)
    print(
        "check vs torch: encoder max |diff| %.2e (max |embedding| %.2f); decoder (B,N in 1x1, 5x1, 64x1, 3x2 + padding) "
        "max |diff| iou %.2e, low_res_masks %.2e" % (enc_diff, float(want_emb.abs().max()), worst["iou_predictions"], worst["low_res_masks"])
    )
    if enc_rel > ENCODER_REL_TOL or worst_rel > DECODER_REL_TOL:
        sys.exit("export_sam: ONNX output differs from PyTorch beyond the tolerance (relative %.0e)" % ENCODER_REL_TOL)
    return {"encoder": enc_diff, **worst}


def main():
    args = parse_args()
    try:
        import torch
    except ImportError as e:
        sys.exit("export_sam: needs torch (pip install torch): %s" % e)
    sa = import_segment_anything(args.segment_anything)
    print("export_sam: segment_anything from %s" % os.path.dirname(sa.__file__))
    sam = build_sam(args, sa, torch)
    if args.checkpoint:
        source = "segment-anything %s checkpoint %s" % (args.model_type, os.path.basename(args.checkpoint))
        name = args.name or os.path.splitext(os.path.basename(args.checkpoint))[0]
    else:
        kind = "tiny" if args.tiny else args.model_type
        source = "random weights (seed %d), %s architecture; knows nothing" % (args.seed, kind)
        name = args.name or "%s-random" % kind
    enc_path, dec_path = export(sam, args.out, torch, args.opset, args.external_data)
    for p in (enc_path, dec_path):
        size = os.path.getsize(p) + (os.path.getsize(p + ".data") if os.path.exists(p + ".data") else 0)
        print("wrote %s (%.1f MB)" % (p, size / 1e6))
    print("wrote %s" % write_sam_json(args.out, name, sam, source))
    if not args.no_check:
        check(sam, sa, torch, enc_path, dec_path)


if __name__ == "__main__":
    main()
