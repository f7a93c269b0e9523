#!/usr/bin/env python3
"""Regenerates clip_tokens_cleaning.json: OpenCLIP token ids for text that exercises the
cleaning steps (ftfy.fix_text, html.unescape twice, whitespace, lower-casing, truncation).

Needs `ftfy`, `regex`, `numpy` and open_clip's tokenizer.py. torch is not needed: the
tokenizer only uses it to build the output tensor, so a numpy stand-in is injected.

    pip install ftfy regex numpy
    pip download --no-deps open_clip_torch -d /tmp/oc && unzip -o /tmp/oc/open_clip_torch-*.whl -d /tmp/oc/src
    python3 crates/text/tools/gen_cleaning_cases.py /tmp/oc/src/open_clip/tokenizer.py \
        > crates/text/src/testdata/clip_tokens_cleaning.json
"""
import importlib.util
import json
import sys
import types

import numpy as np

CASES = [
    "Tom &amp;amp; Jerry",
    "a&amp;amp;amp;b",
    "&lt;b&gt;bold&lt;/b&gt; <i>x</i> &amp;amp;",
    "line one &eacute;\nline <two> &amp;amp;amp;\nline three &amp;amp;amp;",
    "P&EACUTE;REZ and BUNDESSTRA&SZLIG;E",
    "&ampx &notit; &#65&#x42;&#0; &#128; &#1; &#xD800; &#99999999999;",
    "&#59; &#x3b; &unknown; & ; &",
    "“double” ‘single’ ‚low‛ „dlow‟ ʼmod",
    "ＦＵＬＬＷＩＤＴＨ　ｔｅｘｔ！ ｶﾀｶﾅ",
    "ﬁne ﬂower ﬀ ﬃ ﬄ ﬅ ﬆ Ĳssel ǆ",
    "cafe\u0301 vs café, n\u0303",
    "c1 \u0080 \u0093quoted\u0094 \u0081",
    "\x1b[31mred\x1b[0m and \x07bell\x00nul\x7fdel\ufeffbom\u206a",
    "tabs\tand\nnewlines\r\nand\u2028seps\u00a0nbsp\u3000wide\x1cfs",
    "ΣΊΣΥΦΟΣ ὈΔΥΣΣΕΎΣ straße İstanbul",
    "zero\u200bwidth",
    "<START_OF_TEXT>shout<END_OF_TEXT>after",
    "I'M SURE YOU'LL SEE THEY'D WE'VE",
    "1234567890 ½ ² ٣",
    "dog " * 80,
    "supercalifragilistic" * 10,
    "a photo of a " + "very " * 74 + "cat",
    "",
]


def load(path):
    stub = types.ModuleType("torch")
    stub.Tensor = np.ndarray
    stub.LongTensor = np.ndarray
    stub.long = np.int64
    stub.bool = np.bool_
    stub.full = lambda shape, fill, dtype=None: np.full(shape, fill, dtype=dtype)
    stub.zeros_like = lambda a, dtype=None: np.zeros_like(a, dtype=dtype)
    stub.tensor = lambda x, dtype=None: np.array(x, dtype=dtype)
    sys.modules["torch"] = stub
    spec = importlib.util.spec_from_file_location("oc_tokenizer", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def main():
    mod = load(sys.argv[1])
    tok = mod.SimpleTokenizer()
    import ftfy
    out = []
    for text in CASES:
        ids = tok([text])[0].tolist()
        while ids and ids[-1] == 0:
            ids.pop()
        out.append({"text": text, "cleaned": mod._clean_lower(text), "ids": ids})
    json.dump(
        {
            "tokenizer": "open_clip %s SimpleTokenizer (clean='lower'), ftfy %s, CPython %d.%d; "
            "trailing zero padding omitted" % (getattr(mod, "__version__", "4.3.0"), ftfy.__version__,
                                             *sys.version_info[:2]),
            "cases": out,
        },
        sys.stdout,
        ensure_ascii=False,
        indent=1,
    )
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
