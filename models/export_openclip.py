#!/usr/bin/env python3
"""Exports an OpenCLIP text tower (or, with --tower image, its image tower) to ONNX for lightsplat.

    pip install torch open_clip_torch onnx onnxruntime
    python3 models/export_openclip.py                       # ViT-B-16 / laion2b_s34b_b88k (LangSplat's)
    python3 models/export_openclip.py --model ViT-B-32 --pretrained laion2b_s34b_b79k --out b32.onnx
    python3 models/export_openclip.py --pretrained none --tiny --out /tmp/tiny.onnx   # logic check only
    python3 models/export_openclip.py --tower image         # the image tower -> .../image.onnx

The exported graph takes int64 token ids [batch, sequence] (input `input_ids`) and returns the
L2-normalised text embedding [batch, embed_dim] (output `text_embeds`), exactly
`model.encode_text(ids, normalize=True)`. Both axes are dynamic: lightsplat feeds only the
tokens up to EOT. That is exact for CLIP because text attention is causal (the [77, 77] causal
mask is sliced to [L, L] here) and the embedding is read at EOT; for a short query it is several
times faster than the 77-token row. A tower without a causal mask (e.g. bidirectional ones) is
exported with a fixed 77-token axis instead, and lightsplat then pads.

After exporting, the script checks with onnxruntime (when installed) that the ONNX output for
the unpadded ids and for the 77-padded ids matches PyTorch's encode_text on the padded ids.

With `--tower image` it exports the image tower instead (default output image.onnx beside the
text tower's model.onnx): input `pixel_values` float32 [batch, 3, 224, 224], already resized and
CLIP-normalised (LangSplat's mean/std), output `image_embeds` float32 [batch, embed_dim] =
`model.encode_image(x)` **not** normalised (LangSplat divides by the norm afterwards; lightsplat
L2-normalises). The batch axis is dynamic. The check compares onnxruntime with encode_image on
random inputs (batch 1 and 3). If the output folder has an encoder.json (the text tower's), an
"image_tower" entry is added to it; otherwise a new one is written.

Downloading pretrained weights needs network access to the Hugging Face hub (open_clip fetches
them); `--pretrained none` exports randomly initialised weights, which is enough to test the
export and the Rust side's plumbing but gives meaningless embeddings.
"""
import argparse
import json
import os
import sys

# The tiny image tower (--tiny --tower image): OpenCLIP's VisionTransformer at CLIP's 224 input,
# 49 patches of 32, width 32 (1 head), 2 layers, projected to 512; about 0.6 MB as float32.
TINY_VISION = dict(image_size=224, layers=2, width=32, head_width=32, patch_size=32)
# CLIP's normalisation, as LangSplat's preprocess.py writes it.
CLIP_MEAN = [0.48145466, 0.4578275, 0.40821073]
CLIP_STD = [0.26862954, 0.26130258, 0.27577711]

CHECK_TEXTS = [
    "a photo of a cat",
    "red mug",
    "the quick brown fox jumps over the lazy dog",
    "",
    " ".join("word%d" % i for i in range(60)),  # truncated to 77 tokens
]


def parse_args():
    ap = argparse.ArgumentParser(description="Export an OpenCLIP text tower to ONNX.")
    ap.add_argument("--model", default="ViT-B-16", help="open_clip model name (default ViT-B-16)")
    ap.add_argument(
        "--pretrained",
        default="laion2b_s34b_b88k",
        help="open_clip pretrained tag or checkpoint path; 'none' for random weights "
        "(default laion2b_s34b_b88k, the weights LangSplat's features use)",
    )
    ap.add_argument(
        "--tower",
        default="text",
        choices=("text", "image"),
        help="which tower to export (default text)",
    )
    ap.add_argument(
        "--out",
        default=None,
        help="output .onnx (default models/<model>-<pretrained>/model.onnx, image.onnx for --tower image)",
    )
    ap.add_argument("--opset", type=int, default=17)
    ap.add_argument(
        "--fixed-length",
        action="store_true",
        help="export a fixed 77-token sequence axis instead of a dynamic one",
    )
    ap.add_argument(
        "--tiny",
        action="store_true",
        help="shrink the towers (text width 64, 2 layers; tiny vision) to test the export quickly; "
        "only with --pretrained none",
    )
    ap.add_argument("--force", action="store_true", help="export even if the tokenizer is not CLIP BPE")
    ap.add_argument("--no-check", action="store_true", help="skip the onnxruntime comparison")
    return ap.parse_args()


def main():
    args = parse_args()
    try:
        import torch
        import torch.nn.functional as F
        import open_clip
    except ImportError as e:
        sys.exit("export_openclip: needs torch and open_clip_torch (pip install torch open_clip_torch): %s" % e)

    pretrained = None if args.pretrained.lower() in ("none", "") else args.pretrained
    if args.tiny and pretrained is not None:
        sys.exit("export_openclip: --tiny changes the architecture; use it with --pretrained none")
    kwargs = {}
    if args.tiny:
        kwargs = dict(
            embed_dim=512,
            text_cfg=dict(context_length=77, vocab_size=49408, width=64, heads=2, layers=2),
            vision_cfg=TINY_VISION if args.tower == "image" else dict(image_size=32, layers=1, width=64, patch_size=16),
        )
    out = args.out or os.path.join(
        os.path.dirname(os.path.abspath(__file__)),
        "%s-%s" % (args.model, pretrained or "random"),
        "model.onnx" if args.tower == "text" else "image.onnx",
    )
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)

    torch.manual_seed(0)
    model = open_clip.create_model(args.model, pretrained=pretrained, device="cpu", **kwargs)
    model.eval()
    tokenizer = open_clip.get_tokenizer(args.model)
    if not isinstance(tokenizer, open_clip.tokenizer.SimpleTokenizer) and not args.force:
        sys.exit(
            "export_openclip: %s uses %s, but lightsplat tokenizes with CLIP's BPE "
            "(SimpleTokenizer); its ids would be wrong. Pick a CLIP-BPE model or pass --force."
            % (args.model, type(tokenizer).__name__)
        )
    if hasattr(torch.backends, "mha") and hasattr(torch.backends.mha, "set_fastpath_enabled"):
        torch.backends.mha.set_fastpath_enabled(False)  # the fused MHA kernel does not export
    if args.tower == "image":
        name = "%s/%s" % (args.model, pretrained or ("random-tiny" if args.tiny else "random"))
        export_image_tower(model, out, name, pretrained, args, torch)
        return

    tower, causal = text_tower(model, torch, F)
    variable = causal and not args.fixed_length
    if not causal and not args.fixed_length:
        print("export_openclip: this text tower has no causal mask; exporting a fixed 77-token axis")

    sample = tokenizer(["a photo of a cat"])  # [1, 77]
    if variable:
        sample = sample[:, : int(sample[0].argmax()) + 1]
    dynamic_axes = {"input_ids": {0: "batch"}, "text_embeds": {0: "batch"}}
    if variable:
        dynamic_axes["input_ids"][1] = "sequence"
    export_kwargs = dict(
        input_names=["input_ids"],
        output_names=["text_embeds"],
        dynamic_axes=dynamic_axes,
        opset_version=args.opset,
        do_constant_folding=True,
    )
    with torch.no_grad():
        try:
            torch.onnx.export(tower, (sample,), out, dynamo=False, **export_kwargs)
        except TypeError:  # torch < 2.5 has no `dynamo` argument
            torch.onnx.export(tower, (sample,), out, **export_kwargs)
    size = os.path.getsize(out)
    print("wrote %s (%.1f MB, %s sequence axis)" % (out, size / 1e6, "dynamic" if variable else "fixed 77"))
    # What lightsplat calls this encoder (and records with scenes whose features it speaks).
    sidecar = os.path.join(os.path.dirname(os.path.abspath(out)), "encoder.json")
    with open(sidecar, "w") as f:
        json.dump(
            {
                "name": "%s/%s" % (args.model, pretrained or ("random-tiny" if args.tiny else "random")),
                "model": args.model,
                "pretrained": pretrained,
                "sequence": "dynamic" if variable else "fixed-77",
                "exported_by": "models/export_openclip.py",
            },
            f,
            indent=2,
        )
    print("wrote %s" % sidecar)

    if not args.no_check:
        check(out, model, tokenizer, variable, torch)


def image_tower(model, torch):
    """A module computing model.encode_image(x) (not normalised) for [batch, 3, S, S]."""

    class ImageTower(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.model = model

        def forward(self, pixel_values):
            return self.model.encode_image(pixel_values, normalize=False)

    return ImageTower().eval()


def image_size_of(model):
    size = model.visual.image_size
    return int(size[0] if isinstance(size, (tuple, list)) else size)


def export_image_tower(model, out, name, pretrained, args, torch):
    side = image_size_of(model)
    tower = image_tower(model, torch)
    export_kwargs = dict(
        input_names=["pixel_values"],
        output_names=["image_embeds"],
        dynamic_axes={"pixel_values": {0: "batch"}, "image_embeds": {0: "batch"}},
        opset_version=args.opset,
        do_constant_folding=True,
    )
    sample = torch.zeros(2, 3, side, side)
    with torch.no_grad():
        try:
            torch.onnx.export(tower, (sample,), out, dynamo=False, **export_kwargs)
        except TypeError:  # torch < 2.5 has no `dynamo` argument
            torch.onnx.export(tower, (sample,), out, **export_kwargs)
    print("wrote %s (%.1f MB, image tower, input %dx%d)" % (out, os.path.getsize(out) / 1e6, side, side))
    with torch.no_grad():
        dim = int(tower(sample[:1]).shape[-1])
    cfg = getattr(model.visual, "preprocess_cfg", None) or {}
    entry = {
        "file": os.path.basename(out),
        "input": "pixel_values",
        "output": "image_embeds",
        "image_size": side,
        "mean": list(cfg.get("mean", CLIP_MEAN)),
        "std": list(cfg.get("std", CLIP_STD)),
        "dim": dim,
        "normalized": False,
    }
    # Beside the text tower its encoder.json gains an entry (readers look only at "name");
    # alone, the image tower gets a sidecar of its own.
    sidecar = os.path.join(os.path.dirname(os.path.abspath(out)), "encoder.json")
    meta = {}
    if os.path.exists(sidecar):
        with open(sidecar) as f:
            meta = json.load(f)
    else:
        meta = {"name": name, "model": args.model, "pretrained": pretrained, "exported_by": "models/export_openclip.py"}
    meta["image_tower"] = entry
    with open(sidecar, "w") as f:
        json.dump(meta, f, indent=2)
    print("wrote %s" % sidecar)
    if not args.no_check:
        check_image(out, tower, side, torch)


def check_image(path, tower, side, torch):
    try:
        import numpy as np
        import onnxruntime as ort
    except ImportError:
        print("export_openclip: onnxruntime not installed; skipped the comparison")
        return None
    session = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    g = torch.Generator().manual_seed(0)
    worst = 0.0
    scale = 1.0
    for batch in (1, 3):
        x = torch.randn(batch, 3, side, side, generator=g)
        with torch.no_grad():
            want = tower(x).numpy()
        got = session.run(None, {"pixel_values": x.numpy()})[0]
        worst = max(worst, float(np.abs(got - want).max()))
        scale = max(scale, float(np.abs(want).max()))
    print("check vs torch encode_image (batch 1 and 3): max |diff| %.2e (max |embedding| %.2f)" % (worst, scale))
    if worst > 1e-4 * scale:
        sys.exit("export_openclip: ONNX output differs from PyTorch by more than 1e-4 (relative)")
    return worst


def text_tower(model, torch, F):
    """A module computing encode_text(ids, normalize=True) for ids of any length L <= 77.

    Returns (module, causal)."""
    text = getattr(model, "text", None)
    if text is None:
        # Built-in CLIP tower (ViT-B-16 etc.): encode_text adds the full [77] positional
        # embedding and the [77, 77] mask, so slice both to the input's length here.
        parts = model
    elif all(hasattr(text, a) for a in ("token_embedding", "positional_embedding", "transformer", "ln_final")):
        parts = text  # open_clip TextTransformer (CustomTextCLIP)
        if getattr(text, "cls_emb", None) is not None:
            sys.exit("export_openclip: text towers with a CLS token (CoCa) are not supported")
    else:
        sys.exit(
            "export_openclip: %s has a %s text tower; only open_clip's own CLIP text "
            "transformer is supported" % (type(model).__name__, type(text).__name__)
        )
    attn_mask = getattr(parts, "attn_mask", None)
    pool_type = getattr(parts, "text_pool_type", None) or getattr(parts, "pool_type", "argmax")
    if pool_type not in ("argmax", "eos", "last", "first"):
        sys.exit("export_openclip: pool type %r is not supported" % pool_type)
    eos_id = getattr(parts, "text_eos_id", None) or getattr(parts, "eos_id", None) or 49407
    final_ln_after_pool = bool(getattr(parts, "final_ln_after_pool", False))
    batch_first = getattr(parts.transformer, "batch_first", True)

    class TextTower(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.parts = parts

        def forward(self, input_ids):
            p = self.parts
            seq = input_ids.shape[1]
            x = p.token_embedding(input_ids)
            x = x + p.positional_embedding[:seq]
            mask = p.attn_mask[:seq, :seq] if attn_mask is not None else None
            if not batch_first:
                x = x.permute(1, 0, 2)
            x = p.transformer(x, attn_mask=mask)
            if not batch_first:
                x = x.permute(1, 0, 2)
            if not final_ln_after_pool:
                x = p.ln_final(x)
            rows = torch.arange(x.shape[0])
            if pool_type == "argmax":
                x = x[rows, input_ids.argmax(dim=-1)]
            elif pool_type == "eos":
                x = x[rows, (input_ids == eos_id).int().argmax(dim=-1)]
            elif pool_type == "last":
                x = x[:, -1]
            else:
                x = x[:, 0]
            if final_ln_after_pool:
                x = p.ln_final(x)
            proj = p.text_projection
            if proj is not None:
                x = proj(x) if isinstance(proj, torch.nn.Linear) else x @ proj
            return F.normalize(x, dim=-1)

    causal = attn_mask is not None and pool_type in ("argmax", "eos")
    return TextTower().eval(), causal


def check(path, model, tokenizer, variable, torch):
    try:
        import numpy as np
        import onnxruntime as ort
    except ImportError:
        print("export_openclip: onnxruntime not installed; skipped the comparison")
        return
    session = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    tokens = tokenizer(CHECK_TEXTS)
    with torch.no_grad():
        want = model.encode_text(tokens, normalize=True).numpy()
    padded = session.run(None, {"input_ids": tokens.numpy().astype(np.int64)})[0]
    worst_padded = float(np.abs(padded - want).max())
    worst_var = 0.0
    if variable:
        for i, row in enumerate(tokens.numpy()):
            ids = row[: int(row.argmax()) + 1][None, :].astype(np.int64)
            got = session.run(None, {"input_ids": ids})[0][0]
            worst_var = max(worst_var, float(np.abs(got - want[i]).max()))
    print(
        "check vs torch encode_text (%d texts): max |diff| padded-77 %.2e%s"
        % (len(CHECK_TEXTS), worst_padded, ", up-to-EOT %.2e" % worst_var if variable else "")
    )
    if max(worst_padded, worst_var) > 1e-4:
        sys.exit("export_openclip: ONNX output differs from PyTorch by more than 1e-4")


if __name__ == "__main__":
    main()
