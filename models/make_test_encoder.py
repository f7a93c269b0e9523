#!/usr/bin/env python3
"""Builds the small CLIP-shaped text encoders lightsplat's tests run, and their references.

    pip install onnx numpy
    python3 models/make_test_encoder.py            # writes models/test-encoder/

Deterministic: fixed seeds and a fixed graph, so every run writes the same bytes.

Outputs (under --out, default models/test-encoder/):
  model.onnx            variable-length text tower: int64 input_ids [batch, sequence] ->
                        float32 text_embeds [batch, 512]; width 64, float16 token table
                        (about 6.5 MB); words dominate its embeddings (see make_weights)
  model-fixed77.onnx    the same graph with a fixed 77-token axis, width 4, dim 256 (about 0.8 MB),
                        for the fixed-length feed and the dimension-mismatch check
  reference.json        for each model and a handful of texts: OpenCLIP token ids and the
                        embedding computed here in numpy (float64) from the same weights,
                        independently of ONNX Runtime
  bad/*.onnx            tiny models with the wrong inputs/outputs, for error tests

The graph is CLIP's text tower in miniature: token embedding Gather, positional embedding
sliced to the sequence length, one pre-LN causal self-attention block (the [77, 77] causal mask
sliced to [L, L], as OpenCLIP's export must), final LayerNorm, pooling at argmax(ids) (EOT,
49407, is the largest id), projection MatMul, L2 normalisation. Because attention is causal
and pooling happens at EOT, feeding the ids up to EOT and feeding them zero-padded to 77 give
the same embedding; the Rust tests check both against reference.json.

The weights are random: the embeddings mean nothing, they only pin down the computation.
"""
import argparse
import json
import os

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

VOCAB = 49408
CONTEXT = 77
OPSET = 17  # LayerNormalization
IR_VERSION = 8

# Token ids from open_clip 4.3.0's SimpleTokenizer (the Rust tokenizer must reproduce them).
CASES = [
    ("a photo of a cat", [49406, 320, 1125, 539, 320, 2368, 49407]),
    ("red mug", [49406, 736, 9722, 49407]),
    ("Stainless steel pots", [49406, 12320, 4726, 19234, 49407]),
    (
        "the quick brown fox jumps over the lazy dog 123",
        [49406, 518, 3712, 2866, 3240, 18911, 962, 518, 10753, 1929, 272, 273, 274, 49407],
    ),
    ("\u201cQuoted\u201d caf\u00e9 &amp; bar", [49406, 257, 27706, 257, 15304, 261, 2411, 49407]),
    ("", [49406, 49407]),
    # A literal <end_of_text> in the text: CLIP pools at the first EOT.
    ("hello<end_of_text>world", [49406, 3306, 49407, 1002, 49407]),
    # 60 words: more than 77 tokens, truncated with EOT last.
    (
        " ".join("word%d" % i for i in range(60)),
        [
            49406, 2653, 271, 2653, 272, 2653, 273, 2653, 274, 2653, 275, 2653, 276,
            2653, 277, 2653, 278, 2653, 279, 2653, 280, 2653, 272, 271, 2653, 272,
            272, 2653, 272, 273, 2653, 272, 274, 2653, 272, 275, 2653, 272, 276,
            2653, 272, 277, 2653, 272, 278, 2653, 272, 279, 2653, 272, 280, 2653,
            273, 271, 2653, 273, 272, 2653, 273, 273, 2653, 273, 274, 2653, 273,
            275, 2653, 273, 276, 2653, 273, 277, 2653, 273, 278, 2653, 49407,
        ],
    ),
]


SOT, EOT = 49406, 49407


def make_weights(width, dim, seed, words_dominate):
    """Random weights. With words_dominate, the special tokens and positions are small and the
    attention nearly uniform, so the pooled EOT feature is mostly the mean of the words' values:
    different words give clearly different embeddings and "green apple" lands near "apple"
    (the synthetic benchmark builds its classes from these embeddings). Without it, every
    embedding is dominated by the shared EOT and position vectors (cosines 0.5-0.9 between any
    two texts), which is enough to pin down the computation but not to tell classes apart."""
    rng = np.random.default_rng(seed)

    def normal(shape, std):
        return (rng.standard_normal(shape) * std).astype(np.float32)

    tokens = normal((VOCAB, width), 0.5)
    if words_dominate:
        tokens[[SOT, EOT]] *= 0.05
    qk_std = width**-0.5 * (0.2 if words_dominate else 1.0)
    vo_std = width**-0.5 * (2.0 if words_dominate else 1.0)
    w = {
        # float16 halves the file; the graph casts it to float32 right after the Gather.
        "token_embedding": tokens.astype(np.float16) if words_dominate else tokens,
        "positional_embedding": normal((CONTEXT, width), 0.02 if words_dominate else 0.1),
        "ln_1.weight": (1.0 + normal((width,), 0.1)).astype(np.float32),
        "ln_1.bias": normal((width,), 0.1),
        "attn.q": normal((width, width), qk_std),
        "attn.k": normal((width, width), qk_std),
        "attn.v": normal((width, width), vo_std),
        "attn.out": normal((width, width), vo_std),
        "ln_final.weight": (1.0 + normal((width,), 0.1)).astype(np.float32),
        "ln_final.bias": normal((width,), 0.1),
        "text_projection": normal((width, dim), width**-0.5),
    }
    mask = np.triu(np.full((CONTEXT, CONTEXT), -np.inf, dtype=np.float32), 1)
    w["attn_mask"] = mask
    w["attn.scale"] = np.array(width**-0.5, dtype=np.float32)
    return w


def build_graph(w, width, dim, fixed):
    seq = CONTEXT if fixed else "sequence"
    inits = [numpy_helper.from_array(v, name=k) for k, v in w.items()]
    inits += [
        numpy_helper.from_array(np.array([0], dtype=np.int64), "zero1"),
        numpy_helper.from_array(np.array([1], dtype=np.int64), "one1"),
        numpy_helper.from_array(np.array([2], dtype=np.int64), "two1"),
        numpy_helper.from_array(np.array([0, 0], dtype=np.int64), "zero2"),
        numpy_helper.from_array(np.array([0, 1], dtype=np.int64), "axes01"),
    ]
    N = helper.make_node
    half = w["token_embedding"].dtype == np.float16
    nodes = [
        N("Gather", ["token_embedding", "input_ids"], ["tok16" if half else "tok"], axis=0),
    ]
    if half:
        nodes.append(N("Cast", ["tok16"], ["tok"], to=TensorProto.FLOAT))
    nodes += [
        # L = shape(input_ids)[1], kept as a 1-element tensor for Slice.
        N("Shape", ["input_ids"], ["ids_shape"]),
        N("Slice", ["ids_shape", "one1", "two1"], ["seq_len"]),
        N("Slice", ["positional_embedding", "zero1", "seq_len", "zero1"], ["pos"]),
        N("Add", ["tok", "pos"], ["x0"]),
        N("LayerNormalization", ["x0", "ln_1.weight", "ln_1.bias"], ["h"], axis=-1, epsilon=1e-5),
        N("MatMul", ["h", "attn.q"], ["q"]),
        N("MatMul", ["h", "attn.k"], ["k"]),
        N("MatMul", ["h", "attn.v"], ["v"]),
        N("Transpose", ["k"], ["kt"], perm=[0, 2, 1]),
        N("MatMul", ["q", "kt"], ["scores_raw"]),
        N("Mul", ["scores_raw", "attn.scale"], ["scores_scaled"]),
        N("Concat", ["seq_len", "seq_len"], ["mask_end"], axis=0),
        N("Slice", ["attn_mask", "zero2", "mask_end", "axes01"], ["mask"]),
        N("Add", ["scores_scaled", "mask"], ["scores"]),
        N("Softmax", ["scores"], ["attn"], axis=-1),
        N("MatMul", ["attn", "v"], ["ctx"]),
        N("MatMul", ["ctx", "attn.out"], ["attn_out"]),
        N("Add", ["x0", "attn_out"], ["x1"]),
        N("LayerNormalization", ["x1", "ln_final.weight", "ln_final.bias"], ["xf"], axis=-1,
          epsilon=1e-5),
        # CLIP pooling: the features at argmax(ids), i.e. the (first) EOT.
        N("ArgMax", ["input_ids"], ["eot"], axis=1, keepdims=1),
        N("GatherND", ["xf", "eot"], ["pooled"], batch_dims=1),
        N("MatMul", ["pooled", "text_projection"], ["proj"]),
        N("ReduceL2", ["proj"], ["norm"], axes=[1], keepdims=1),
        N("Div", ["proj", "norm"], ["text_embeds"]),
    ]
    graph = helper.make_graph(
        nodes,
        "lightsplat_test_text_encoder",
        [helper.make_tensor_value_info("input_ids", TensorProto.INT64, ["batch", seq])],
        [helper.make_tensor_value_info("text_embeds", TensorProto.FLOAT, ["batch", dim])],
        initializer=inits,
    )
    return finish(graph, "CLIP-shaped random text tower for lightsplat tests (width %d)" % width)


def finish(graph, doc):
    model = helper.make_model(
        graph,
        opset_imports=[helper.make_opsetid("", OPSET)],
        producer_name="lightsplat/models/make_test_encoder.py",
        producer_version="1",
        ir_version=IR_VERSION,
        doc_string=doc,
    )
    onnx.checker.check_model(model, full_check=True)
    return model


def layer_norm(x, g, b, eps=1e-5):
    mu = x.mean(-1, keepdims=True)
    var = ((x - mu) ** 2).mean(-1, keepdims=True)
    return (x - mu) / np.sqrt(var + eps) * g + b


def reference_embedding(w, ids):
    """The same computation in float64 numpy, for one unpadded row."""
    f = {k: v.astype(np.float64) for k, v in w.items()}
    ids = np.asarray(ids, dtype=np.int64)
    n = len(ids)
    x = f["token_embedding"][ids] + f["positional_embedding"][:n]
    h = layer_norm(x, f["ln_1.weight"], f["ln_1.bias"])
    q, k, v = h @ f["attn.q"], h @ f["attn.k"], h @ f["attn.v"]
    s = q @ k.T * f["attn.scale"] + f["attn_mask"][:n, :n]
    s = np.exp(s - s.max(-1, keepdims=True))
    a = s / s.sum(-1, keepdims=True)
    x = x + (a @ v) @ f["attn.out"]
    x = layer_norm(x, f["ln_final.weight"], f["ln_final.bias"])
    y = x[int(np.argmax(ids))] @ f["text_projection"]
    return y / np.linalg.norm(y)


def bad_models():
    N = helper.make_node
    vi = helper.make_tensor_value_info
    out = {}
    out["float-input.onnx"] = finish(
        helper.make_graph(
            [N("Identity", ["input_ids"], ["text_embeds"])],
            "bad_float_input",
            [vi("input_ids", TensorProto.FLOAT, ["batch", "sequence"])],
            [vi("text_embeds", TensorProto.FLOAT, ["batch", "sequence"])],
        ),
        "float token input (must be rejected)",
    )
    out["two-inputs.onnx"] = finish(
        helper.make_graph(
            [
                N("Add", ["input_ids", "attention_mask"], ["s"]),
                N("Cast", ["s"], ["text_embeds"], to=TensorProto.FLOAT),
            ],
            "bad_two_inputs",
            [
                vi("input_ids", TensorProto.INT64, ["batch", "sequence"]),
                vi("attention_mask", TensorProto.INT64, ["batch", "sequence"]),
            ],
            [vi("text_embeds", TensorProto.FLOAT, ["batch", "sequence"])],
        ),
        "two inputs (must be rejected)",
    )
    out["rank3-output.onnx"] = finish(
        helper.make_graph(
            [
                N("Cast", ["input_ids"], ["f"], to=TensorProto.FLOAT),
                N("Unsqueeze", ["f", "axis2"], ["text_embeds"]),
            ],
            "bad_rank3_output",
            [vi("input_ids", TensorProto.INT64, ["batch", "sequence"])],
            [vi("text_embeds", TensorProto.FLOAT, ["batch", "sequence", 1])],
            initializer=[numpy_helper.from_array(np.array([2], dtype=np.int64), "axis2")],
        ),
        "rank-3 output (must be rejected)",
    )
    return out


def main():
    here = os.path.dirname(os.path.abspath(__file__))
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=os.path.join(here, "test-encoder"))
    args = ap.parse_args()
    os.makedirs(os.path.join(args.out, "bad"), exist_ok=True)

    for text, ids in CASES:
        assert ids[0] == 49406 and ids[-1] == 49407 and len(ids) <= CONTEXT, text

    specs = [
        # file, width, dim, fixed 77, seed, words dominate
        ("model.onnx", 64, 512, False, 0, True),
        ("model-fixed77.onnx", 4, 256, True, 1, False),
    ]
    reference = {
        "generator": "models/make_test_encoder.py (numpy float64 from the ONNX initializers)",
        "models": {},
    }
    for name, width, dim, fixed, seed, words in specs:
        w = make_weights(width, dim, seed, words)
        model = build_graph(w, width, dim, fixed)
        with open(os.path.join(args.out, name), "wb") as f:
            f.write(model.SerializeToString())
        cases = []
        for text, ids in CASES:
            emb = reference_embedding(w, ids)
            cases.append(
                {"text": text, "ids": ids, "embedding": [float("%.9g" % x) for x in emb]}
            )
        reference["models"][name] = {
            "input": "input_ids",
            "output": "text_embeds",
            "width": width,
            "dim": dim,
            "seq": CONTEXT if fixed else None,
            "cases": cases,
        }
        print("wrote %s (%d bytes)" % (os.path.join(args.out, name),
                                       os.path.getsize(os.path.join(args.out, name))))
    with open(os.path.join(args.out, "reference.json"), "w") as f:
        json.dump(reference, f, ensure_ascii=False, indent=1)
        f.write("\n")
    for name, model in bad_models().items():
        with open(os.path.join(args.out, "bad", name), "wb") as f:
            f.write(model.SerializeToString())
    print("wrote reference.json and bad/")


if __name__ == "__main__":
    main()
