#!/usr/bin/env python3
"""Numerical reference (numpy, float64) of the two frozen encoders, independent of the Rust code.

    encoders_ref.py vision --weights E.safetensors --image I.safetensors --stride 16|32 \
                           --out F.safetensors [--logits]
    encoders_ref.py text   --model DIR --text "some instruction" [--max-tokens 32] --out T.safetensors
    encoders_ref.py image  --out I.safetensors [--height 240 --width 320 --seed 0]

vision: EfficientNet-Lite0 (lukemelas state-dict names, BatchNorm unfused, as written by
tools/convert_efficientnet.py). `I` holds tensor `image`, uint8 (H, W, 3) RGB. Writes
`features` float32: `--stride 16` -> output of block 10, (1, 112, ceil(H/16), ceil(W/16));
`--stride 32` -> head output, (1, 1280, ceil(H/32), ceil(W/32)). Preprocessing: (x - 127)/128,
the TF EfficientNet-Lite convention the stem's BatchNorm statistics fit (eatr-policy uses it);
`--normalize imagenet` uses x/255 and the ImageNet mean/std instead, for comparison. `--logits` (stride 32 only)
also writes `logits` (1, 1000): global average pool of the head output -> `_fc`.

text: all-MiniLM-L6-v2 (BERT). Own uncased WordPiece tokenizer from vocab.txt, BERT forward
from model.safetensors + config.json. Writes `ids` int64 (N,) and `hidden` float32
(1, N, hidden), the last hidden state (no pooling).

image: writes a deterministic synthetic test image (`image`, uint8 (H, W, 3)).

Needs nothing but numpy (and the standard library).
"""
import argparse
import json
import math
import os
import re
import sys
import time
import unicodedata

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from eatr_ref import read_safetensors, write_safetensors  # noqa: E402

# ----------------------------------------------------------------------------- vision

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
BN_EPS = 1e-3
# kernel, stride of the stage's first block, expand ratio, in, out, repeats
LITE0_STAGES = [(3, 1, 1, 32, 16, 1), (3, 2, 6, 16, 24, 2), (5, 2, 6, 24, 40, 2),
                (3, 2, 6, 40, 80, 3), (5, 1, 6, 80, 112, 3), (5, 2, 6, 112, 192, 4),
                (3, 1, 6, 192, 320, 1)]
STRIDE16_BLOCK = 10  # last block of the 112-channel stage


def lite0_blocks():
    """(kernel, stride, expand, in, out) of each of the 16 MBConv blocks."""
    blocks = []
    for k, s, e, cin, cout, r in LITE0_STAGES:
        for i in range(r):
            blocks.append((k, s if i == 0 else 1, e, cin if i == 0 else cout, cout))
    return blocks


def same_pad(n, k, s):
    """TensorFlow SAME padding: (out, pad_before, pad_after)."""
    out = -(-n // s)
    total = max((out - 1) * s + k - n, 0)
    return out, total // 2, total - total // 2


def pad_same(x, k, s):
    _, h, w = x.shape
    ho, pt, pb = same_pad(h, k, s)
    wo, pl, pr = same_pad(w, k, s)
    if pt or pb or pl or pr:
        x = np.pad(x, ((0, 0), (pt, pb), (pl, pr)))
    return x, ho, wo


def conv_dense(x, w, s):
    """Dense conv, x (Cin, H, W), w (Cout, Cin, k, k), SAME padding, no bias."""
    cout, cin, k, k2 = w.shape
    assert k == k2 and x.shape[0] == cin, (w.shape, x.shape)
    if k == 1 and s == 1:
        _, h, wd = x.shape
        return (w.reshape(cout, cin) @ x.reshape(cin, h * wd)).reshape(cout, h, wd)
    xp, ho, wo = pad_same(x, k, s)
    xp = np.ascontiguousarray(xp)
    sc, sh, sw = xp.strides
    cols = np.lib.stride_tricks.as_strided(
        xp, shape=(cin, k, k, ho, wo), strides=(sc, sh, sw, sh * s, sw * s), writeable=False)
    cols = cols.reshape(cin * k * k, ho * wo)  # copies
    return (w.reshape(cout, cin * k * k) @ cols).reshape(cout, ho, wo)


def conv_depthwise(x, w, s):
    """Depthwise conv, x (C, H, W), w (C, 1, k, k), SAME padding, no bias."""
    c, one, k, k2 = w.shape
    assert one == 1 and k == k2 and x.shape[0] == c, (w.shape, x.shape)
    xp, ho, wo = pad_same(x, k, s)
    out = np.zeros((c, ho, wo))
    for i in range(k):
        for j in range(k):
            tap = xp[:, i:i + s * (ho - 1) + 1:s, j:j + s * (wo - 1) + 1:s]
            out += w[:, 0, i, j][:, None, None] * tap
    return out


def relu6(x):
    return np.clip(x, 0.0, 6.0)


class Lite0:
    def __init__(self, weights):
        self.w = {k: np.asarray(v, dtype=np.float64) for k, v in weights.items()}
        self.check()

    def t(self, name):
        if name not in self.w:
            raise SystemExit(f"weights: tensor `{name}` missing")
        return self.w[name]

    def check(self):
        """Check the weight shapes against the architecture described above."""
        expect = {"_conv_stem.weight": (32, 3, 3, 3), "_conv_head.weight": (1280, 320, 1, 1),
                  "_fc.weight": (1000, 1280), "_fc.bias": (1000,)}
        for p, c in (("_bn0", 32), ("_bn1", 1280)):
            for q in ("weight", "bias", "running_mean", "running_var"):
                expect[f"{p}.{q}"] = (c,)
        for n, (k, _s, e, cin, cout) in enumerate(lite0_blocks()):
            mid = cin * e
            b = f"_blocks.{n}."
            if e != 1:
                expect[b + "_expand_conv.weight"] = (mid, cin, 1, 1)
                bns = [("_bn0", mid), ("_bn1", mid), ("_bn2", cout)]
            else:
                bns = [("_bn1", mid), ("_bn2", cout)]
            expect[b + "_depthwise_conv.weight"] = (mid, 1, k, k)
            expect[b + "_project_conv.weight"] = (cout, mid, 1, 1)
            for p, c in bns:
                for q in ("weight", "bias", "running_mean", "running_var"):
                    expect[b + f"{p}.{q}"] = (c,)
        bad = [f"{k}: expected {v}, found {tuple(self.w[k].shape) if k in self.w else 'nothing'}"
               for k, v in expect.items() if k not in self.w or tuple(self.w[k].shape) != v]
        extra = sorted(set(self.w) - set(expect))
        if bad or extra:
            raise SystemExit("weights do not match EfficientNet-Lite0:\n  " +
                             "\n  ".join(bad + [f"unexpected tensor {k}" for k in extra]))

    def bn(self, name, x):
        w, b = self.t(name + ".weight"), self.t(name + ".bias")
        m, v = self.t(name + ".running_mean"), self.t(name + ".running_var")
        scale = w / np.sqrt(v + BN_EPS)
        return (x - m[:, None, None]) * scale[:, None, None] + b[:, None, None]

    def block(self, n, x, spec):
        k, s, e, cin, cout = spec
        b = f"_blocks.{n}."
        h = x
        if e != 1:
            h = relu6(self.bn(b + "_bn0", conv_dense(h, self.t(b + "_expand_conv.weight"), 1)))
        h = relu6(self.bn(b + "_bn1", conv_depthwise(h, self.t(b + "_depthwise_conv.weight"), s)))
        h = self.bn(b + "_bn2", conv_dense(h, self.t(b + "_project_conv.weight"), 1))
        if s == 1 and cin == cout:
            h = h + x
        return h

    def forward(self, x, stride):
        """x (3, H, W) normalized; returns (C, H', W') features at the requested stride."""
        h = relu6(self.bn("_bn0", conv_dense(x, self.t("_conv_stem.weight"), 2)))
        for n, spec in enumerate(lite0_blocks()):
            h = self.block(n, h, spec)
            if stride == 16 and n == STRIDE16_BLOCK:
                return h
        return relu6(self.bn("_bn1", conv_dense(h, self.t("_conv_head.weight"), 1)))

    def classify(self, head):
        pooled = head.mean(axis=(1, 2))
        return self.t("_fc.weight") @ pooled + self.t("_fc.bias")


def preprocess(image, normalize="lite"):
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise SystemExit(f"image: expected uint8 (H, W, 3), found {image.dtype} {image.shape}")
    if normalize == "lite":
        # the TensorFlow EfficientNet-Lite preprocessing: (pixel - 127) / 128
        x = (image.astype(np.float64) - 127.0) / 128.0
    else:
        x = image.astype(np.float64) / 255.0
        x = (x - np.array(IMAGENET_MEAN)) / np.array(IMAGENET_STD)
    return np.ascontiguousarray(x.transpose(2, 0, 1))  # (3, H, W)


def cmd_vision(args):
    t0 = time.time()
    weights, _ = read_safetensors(args.weights)
    net = Lite0(weights)
    images, _ = read_safetensors(args.image)
    if "image" not in images:
        raise SystemExit(f"{args.image}: no tensor `image`")
    x = preprocess(images["image"], args.normalize)
    feats = net.forward(x, args.stride)
    out = {"features": feats[None].astype(np.float32)}
    if args.logits:
        if args.stride != 32:
            raise SystemExit("--logits needs --stride 32")
        out["logits"] = net.classify(feats)[None].astype(np.float32)
    write_safetensors(args.out, out, {"encoder": "efficientnet-lite0", "stride": str(args.stride)})
    f = out["features"]
    print(f"features {tuple(f.shape)} mean {f.mean():.6f} std {f.std():.6f} "
          f"({time.time() - t0:.2f}s)")
    if args.logits:
        lg = out["logits"][0]
        top = np.argsort(-lg)[:5]
        print("top-5 classes " + ", ".join(f"{i} ({lg[i]:.3f})" for i in top))


def synthetic_image(h, w, seed):
    """Smooth gradient background plus a few coloured rectangles and a disc."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    img = np.stack([60 + 120 * xx / max(w - 1, 1), 80 + 100 * yy / max(h - 1, 1),
                    200 - 90 * (xx + yy) / max(h + w - 2, 1)], axis=-1)
    colours = [(220, 30, 30), (30, 180, 60), (40, 60, 220), (240, 220, 40)]
    for c in colours:
        y0, x0 = rng.integers(0, h * 3 // 4), rng.integers(0, w * 3 // 4)
        dy, dx = rng.integers(h // 10, h // 3), rng.integers(w // 10, w // 3)
        img[y0:y0 + dy, x0:x0 + dx] = c
    cy, cx, r = h * 0.6, w * 0.3, min(h, w) * 0.12
    img[(yy - cy) ** 2 + (xx - cx) ** 2 < r * r] = (250, 250, 250)
    img += rng.normal(0, 3, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def cmd_image(args):
    img = synthetic_image(args.height, args.width, args.seed)
    write_safetensors(args.out, {"image": img}, {"kind": "synthetic", "seed": str(args.seed)})
    print(f"image {img.shape} uint8 -> {args.out}")


# ----------------------------------------------------------------------------- text

SPECIALS = ("[PAD]", "[UNK]", "[CLS]", "[SEP]", "[MASK]")


def _is_cjk(cp):
    return (0x4E00 <= cp <= 0x9FFF or 0x3400 <= cp <= 0x4DBF or 0x20000 <= cp <= 0x2A6DF
            or 0x2A700 <= cp <= 0x2B73F or 0x2B740 <= cp <= 0x2B81F or 0x2B820 <= cp <= 0x2CEAF
            or 0xF900 <= cp <= 0xFAFF or 0x2F800 <= cp <= 0x2FA1F)


def _is_whitespace(ch):
    return ch in " \t\n\r" or unicodedata.category(ch) == "Zs" or ch.isspace()


def _is_control(ch):
    if ch in "\t\n\r":
        return False
    return unicodedata.category(ch).startswith("C")


def _is_punct(ch):
    cp = ord(ch)
    if 33 <= cp <= 47 or 58 <= cp <= 64 or 91 <= cp <= 96 or 123 <= cp <= 126:
        return True
    return unicodedata.category(ch).startswith("P")


class WordPiece:
    """Uncased BERT tokenizer (BertNormalizer + BertPreTokenizer + WordPiece), own code."""

    def __init__(self, vocab_path, max_chars=100):
        with open(vocab_path, encoding="utf-8") as f:
            tokens = f.read().split("\n")
        if tokens and tokens[-1] == "":
            tokens.pop()
        self.vocab = {}
        for i, tok in enumerate(tokens):
            self.vocab.setdefault(tok, i)
        self.max_chars = max_chars
        for s in SPECIALS:
            if s not in self.vocab:
                raise SystemExit(f"{vocab_path}: special token {s} missing")
        self.unk, self.cls, self.sep = self.vocab["[UNK]"], self.vocab["[CLS]"], self.vocab["[SEP]"]

    @staticmethod
    def normalize(text):
        out = []
        for ch in text:
            cp = ord(ch)
            if cp == 0 or cp == 0xFFFD or _is_control(ch):
                continue
            if _is_whitespace(ch):
                out.append(" ")
            elif _is_cjk(cp):
                out.append(f" {ch} ")
            else:
                out.append(ch)
        text = "".join(out)
        # strip accents (NFD, drop non-spacing marks), then lowercase
        text = "".join(c for c in unicodedata.normalize("NFD", text)
                       if unicodedata.category(c) != "Mn")
        return text.lower()

    @staticmethod
    def pre_tokenize(text):
        words, cur = [], []
        for ch in text:
            if _is_whitespace(ch):
                if cur:
                    words.append("".join(cur))
                    cur = []
            elif _is_punct(ch):
                if cur:
                    words.append("".join(cur))
                    cur = []
                words.append(ch)
            else:
                cur.append(ch)
        if cur:
            words.append("".join(cur))
        return words

    def wordpiece(self, word):
        if len(word) > self.max_chars:
            return [self.unk]
        ids, start = [], 0
        while start < len(word):
            end, found = len(word), None
            while end > start:
                piece = word[start:end] if start == 0 else "##" + word[start:end]
                if piece in self.vocab:
                    found = self.vocab[piece]
                    break
                end -= 1
            if found is None:
                return [self.unk]
            ids.append(found)
            start = end
        return ids

    def encode(self, text, max_tokens=None):
        ids = []
        # special tokens in the raw text are matched before normalization (as HF does)
        pattern = "(" + "|".join(re.escape(s) for s in SPECIALS) + ")"
        for part in re.split(pattern, text):
            if part in SPECIALS:
                ids.append(self.vocab[part])
            elif part:
                for w in self.pre_tokenize(self.normalize(part)):
                    ids.extend(self.wordpiece(w))
        if max_tokens is not None:
            if max_tokens < 2:
                raise SystemExit("--max-tokens must be at least 2")
            ids = ids[:max_tokens - 2]
        return [self.cls] + ids + [self.sep]


_erf = np.frompyfunc(math.erf, 1, 1)


def gelu_erf(x):
    return 0.5 * x * (1.0 + _erf(x / math.sqrt(2.0)).astype(np.float64))


def layer_norm(x, w, b, eps):
    m = x.mean(-1, keepdims=True)
    v = ((x - m) ** 2).mean(-1, keepdims=True)
    return (x - m) / np.sqrt(v + eps) * w + b


class Bert:
    def __init__(self, weights, config):
        w = {k: np.asarray(v, dtype=np.float64) for k, v in weights.items()}
        # accept both `embeddings.*` and `bert.embeddings.*`
        if not any(k.startswith("embeddings.") for k in w) and any(k.startswith("bert.") for k in w):
            w = {k[5:]: v for k, v in w.items() if k.startswith("bert.")}
        self.w, self.c = w, config
        act = config.get("hidden_act", "gelu")
        if act != "gelu":
            raise SystemExit(f"config: hidden_act {act!r} not supported (expected exact gelu)")
        if config.get("position_embedding_type", "absolute") != "absolute":
            raise SystemExit("config: only absolute position embeddings are supported")

    def t(self, name):
        if name not in self.w:
            raise SystemExit(f"model: tensor `{name}` missing")
        return self.w[name]

    def lin(self, name, x):
        return x @ self.t(name + ".weight").T + self.t(name + ".bias")

    def ln(self, name, x):
        return layer_norm(x, self.t(name + ".weight"), self.t(name + ".bias"),
                          self.c.get("layer_norm_eps", 1e-12))

    def forward(self, ids):
        n = len(ids)
        if n > self.c.get("max_position_embeddings", 512):
            raise SystemExit(f"{n} tokens exceed max_position_embeddings")
        ids = np.asarray(ids, dtype=np.int64)
        x = (self.t("embeddings.word_embeddings.weight")[ids]
             + self.t("embeddings.position_embeddings.weight")[:n]
             + self.t("embeddings.token_type_embeddings.weight")[0])
        x = self.ln("embeddings.LayerNorm", x)
        d = self.c["hidden_size"]
        heads = self.c["num_attention_heads"]
        dh = d // heads
        for i in range(self.c["num_hidden_layers"]):
            p = f"encoder.layer.{i}."
            q = self.lin(p + "attention.self.query", x).reshape(n, heads, dh).transpose(1, 0, 2)
            k = self.lin(p + "attention.self.key", x).reshape(n, heads, dh).transpose(1, 0, 2)
            v = self.lin(p + "attention.self.value", x).reshape(n, heads, dh).transpose(1, 0, 2)
            s = q @ k.transpose(0, 2, 1) / math.sqrt(dh)
            s = s - s.max(-1, keepdims=True)
            a = np.exp(s)
            a /= a.sum(-1, keepdims=True)
            ctx = (a @ v).transpose(1, 0, 2).reshape(n, d)
            x = self.ln(p + "attention.output.LayerNorm", x + self.lin(p + "attention.output.dense", ctx))
            h = gelu_erf(self.lin(p + "intermediate.dense", x))
            x = self.ln(p + "output.LayerNorm", x + self.lin(p + "output.dense", h))
        return x


def cmd_text(args):
    t0 = time.time()
    tok = WordPiece(os.path.join(args.model, "vocab.txt"))
    ids = tok.encode(args.text, args.max_tokens)
    with open(os.path.join(args.model, "config.json")) as f:
        config = json.load(f)
    weights, _ = read_safetensors(os.path.join(args.model, "model.safetensors"))
    hidden = Bert(weights, config).forward(ids)
    out = {"ids": np.asarray(ids, dtype=np.int64), "hidden": hidden[None].astype(np.float32)}
    write_safetensors(args.out, out, {"encoder": "all-minilm-l6-v2", "text": args.text})
    h = out["hidden"]
    print(f"ids {ids}")
    print(f"hidden {tuple(h.shape)} mean {h.mean():.6f} std {h.std():.6f} "
          f"({time.time() - t0:.2f}s)")


# ----------------------------------------------------------------------------- main

def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    v = sub.add_parser("vision", help="EfficientNet-Lite0 features of an image")
    v.add_argument("--weights", required=True)
    v.add_argument("--image", required=True)
    v.add_argument("--stride", type=int, choices=(16, 32), required=True)
    v.add_argument("--out", required=True)
    v.add_argument("--logits", action="store_true", help="also write ImageNet logits (stride 32)")
    v.add_argument("--normalize", choices=("imagenet", "lite"), default="lite",
                   help="lite: (x - 127)/128, the preprocessing of the TF EfficientNet-Lite "
                        "checkpoints (default, as eatr-policy); imagenet: (x/255 - mean)/std")
    t = sub.add_parser("text", help="MiniLM last hidden state of an instruction")
    t.add_argument("--model", required=True)
    t.add_argument("--text", required=True)
    t.add_argument("--max-tokens", type=int, default=32)
    t.add_argument("--out", required=True)
    i = sub.add_parser("image", help="write a synthetic uint8 test image")
    i.add_argument("--out", required=True)
    i.add_argument("--height", type=int, default=240)
    i.add_argument("--width", type=int, default=320)
    i.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    {"vision": cmd_vision, "text": cmd_text, "image": cmd_image}[args.cmd](args)


if __name__ == "__main__":
    main()
