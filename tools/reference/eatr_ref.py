#!/usr/bin/env python3
"""Numerical reference of POLICY-SPEC in numpy (float64), independent of eatr-policy.

It reads and writes safetensors itself (the format is an 8-byte header length, a JSON
header and raw little-endian data), so it needs nothing but numpy.

    eatr_ref.py eval  --weights W --inputs I --out O [--variant V --preset P]
    eatr_ref.py inputs --out I --batch 2 --tokens 12 --text-tokens 5 --seed 1 [--preset P]
    eatr_ref.py compare --reference O1 --candidate O2 [--tolerance 1e-4]
    eatr_ref.py rewrite --weights W --out W2 --seed 5    # same names/shapes, new values, no metadata
    eatr_ref.py inputs --objective ...                   # plus actions, t, noise for `loss`
    eatr_ref.py loss  --weights W --inputs I --out O [--variant V --preset P]
    eatr_ref.py gradcheck --weights W --inputs I --grads G [--variant V --preset P]

`loss` is POLICY-SPEC's training objective (loss, x_t, v). `gradcheck` checks the
gradients another implementation wrote (`eatrctl model loss --grads G`) against central
finite differences of this file's objective, in float64: per tensor along a random
direction, and element by element at the tensor's largest gradient entries.

The stereo-fusion module of the `stereopolicy` and `stereo-route` variants follows the
module documentation of policy/src/net/stereo_fusion.rs (it is not part of POLICY-SPEC).
"""
import argparse
import json
import struct
import sys

import numpy as np

DTYPES = {"F32": np.float32, "F64": np.float64, "F16": np.float16, "I64": np.int64,
          "I32": np.int32, "I16": np.int16, "I8": np.int8, "U8": np.uint8, "BOOL": np.bool_}
NAMES = {v: k for k, v in DTYPES.items()}

PRESETS = {
    # d, n_h, d_s, d_h, d_r, D, n_e, n_l
    "tiny": (64, 4, 32, 64, 64, 64, 4, 4),
    "cpu": (256, 8, 128, 256, 256, 256, 4, 8),
    "paper": (2048, 16, 256, 512, 1024, 1536, 32, 16),
}
DEFAULT_GROUPS = [list(range(0, 12)), list(range(12, 28)), list(range(28, 30)),
                  list(range(30, 33)), list(range(33, 37))]


def read_safetensors(path):
    with open(path, "rb") as f:
        data = f.read()
    (n,) = struct.unpack("<Q", data[:8])
    header = json.loads(data[8:8 + n])
    meta = header.pop("__metadata__", {}) or {}
    body = data[8 + n:]
    tensors = {}
    for name, info in header.items():
        if info["dtype"] not in DTYPES:
            raise SystemExit(f"{path}: tensor `{name}` has unsupported dtype {info['dtype']}")
        start, end = info["data_offsets"]
        dtype = np.dtype(DTYPES[info["dtype"]]).newbyteorder("<")
        tensors[name] = np.frombuffer(body[start:end], dtype=dtype).reshape(info["shape"])
    return tensors, meta


def write_safetensors(path, tensors, meta=None):
    header, chunks, offset = {}, [], 0
    for name in sorted(tensors):
        arr = np.ascontiguousarray(tensors[name])
        raw = arr.astype(arr.dtype.newbyteorder("<"), copy=False).tobytes()
        header[name] = {"dtype": NAMES[arr.dtype.type], "shape": list(arr.shape),
                        "data_offsets": [offset, offset + len(raw)]}
        chunks.append(raw)
        offset += len(raw)
    if meta:
        header["__metadata__"] = meta
    blob = json.dumps(header).encode()
    blob += b" " * ((8 - len(blob) % 8) % 8)
    with open(path, "wb") as f:
        f.write(struct.pack("<Q", len(blob)))
        f.write(blob)
        for c in chunks:
            f.write(c)


class Net:
    def __init__(self, weights, config):
        self.w = {k: v.astype(np.float64) for k, v in weights.items()}
        self.c = config
        self.read = set()  # names the forward pass read (every trainable tensor of the variant)

    def t(self, name):
        if name not in self.w:
            raise KeyError(f"tensor `{name}` missing")
        self.read.add(name)
        return self.w[name]

    def linear(self, name, x):
        return x @ self.t(name + ".weight").T + self.t(name + ".bias")

    def ln(self, name, x, eps=1e-5):
        y = ln0(x, eps)
        return y * self.t(name + ".weight") + self.t(name + ".bias")

    def mlp(self, name, x):
        return self.linear(name + ".fc2", gelu_tanh(self.linear(name + ".fc1", x)))

    # -- CVAT ------------------------------------------------------------------
    def cvat(self, m, a):
        heads = self.c["cvat_heads"]
        mq = self.ln("cvat.ln_q", m)
        akv = self.ln("cvat.ln_kv", a)
        q = self.linear("cvat.attn.q", mq)
        k = self.linear("cvat.attn.k", akv)
        v = self.linear("cvat.attn.v", akv)
        c0 = self.linear("cvat.attn.o", mha(q, k, v, heads))
        return c0 + self.mlp("cvat.ff", self.ln("cvat.ln_ff", c0))

    # -- state encoders --------------------------------------------------------
    def seg(self, s):
        b = s.shape[0]
        zs = []
        for g, group in enumerate(self.c["groups"]):
            idx = group["state_indices"]
            x = s[:, :, idx].reshape(b, -1)
            z = self.mlp(f"seg.groups.{g}.mlp", self.ln(f"seg.groups.{g}.ln", x))
            zs.append(z + self.t("seg.type_embed.weight")[g])
        z = np.stack(zs, axis=1)
        a = self.linear("seg.attn", z)
        alpha = softmax(a, axis=1)
        pooled = (alpha * z).sum(axis=1)
        return self.mlp("seg.fuse", np.concatenate([pooled, z.mean(axis=1)], axis=-1))

    def flat(self, s):
        x = s.reshape(s.shape[0], -1)
        return self.mlp("flat.mlp", self.ln("flat.ln", x))

    # -- router ----------------------------------------------------------------
    def router(self, m, c, h):
        mb = self.ln("router.ln_m", m)
        cb = self.ln("router.ln_c", c)
        hb = np.broadcast_to(h[:, None, :], mb.shape[:2] + (h.shape[-1],))
        q = np.concatenate([mb, cb, np.abs(mb - cb), mb * cb, hb], axis=-1)
        return sigmoid(self.mlp("router.mlp", q))[..., 0]

    # -- stereo fusion ---------------------------------------------------------
    def fusion(self, m, a):
        heads = self.c["cvat_heads"]
        n, d = m.shape[1], m.shape[2]
        rows, cols = self.c["token_grid"]
        if rows * cols != n:
            rows, cols = 1, n
        cos, sin = rope_tables(n, cols, d // heads)

        def attn(prefix, x, kv):
            q = self.linear(prefix + ".q", x)
            k = self.linear(prefix + ".k", kv)
            v = self.linear(prefix + ".v", kv)
            return self.linear(prefix + ".o", mha(q, k, v, heads, rope=(cos, sin)))

        x, y = m, a
        for l in range(self.c["stereo_layers"]):
            p = f"stereo.layers.{l}"
            xn, yn = self.ln(p + ".ln1", x), self.ln(p + ".ln1", y)
            x = x + attn(p + ".self_attn", xn, xn)
            y = y + attn(p + ".self_attn", yn, yn)
            xn, yn = self.ln(p + ".ln2", x), self.ln(p + ".ln2", y)
            x, y = x + attn(p + ".cross_attn", xn, yn), y + attn(p + ".cross_attn", yn, xn)
            x = x + self.mlp(p + ".ff", self.ln(p + ".ln3", x))
            y = y + self.mlp(p + ".ff", self.ln(p + ".ln3", y))
        return x, y

    # -- context ---------------------------------------------------------------
    def context(self, m, a, l, s):
        v = self.c["variant"]
        out = {}
        if v in ("mono", "wide"):
            tokens = [l, m]
        elif v == "gr00t":
            tokens = [l, m, a]
        elif v == "stereopolicy":
            mf, af = self.fusion(m, a)
            tokens = [l, mf, af]
        elif v == "main-xattn":
            c = self.cvat(m, a)
            out["C"] = c
            tokens = [l, m + c]
        elif v == "cvat":
            c = self.cvat(m, a)
            out["C"] = c
            tokens = [l, m, c]
        elif v in ("cvat-flat", "stereo-route", "eatr"):
            c = self.fusion(m, a)[0] if v == "stereo-route" else self.cvat(m, a)
            h = self.flat(s) if v == "cvat-flat" else self.seg(s)
            r = self.router(m, c, h)
            cr = r[..., None] * c
            out.update(C=c, r=r, h=h, C_routed=cr)
            tokens = [l, m, cr]
        else:
            raise ValueError(f"unknown variant {v}")
        e = self.ln("ctx.ln", np.concatenate(tokens, axis=1))
        return e, out

    # -- expert ----------------------------------------------------------------
    def velocity(self, e, s, x, tau):
        big_d = self.c["expert_width"]
        heads = self.c["expert_heads"]
        b, horizon, _ = x.shape
        tau = tau.astype(np.float64)
        st = self.linear("expert.state_enc.fc2",
                         relu(self.linear("expert.state_enc.fc1", s.reshape(b, -1))))[:, None, :]
        half = big_d // 2
        f = np.exp(-np.arange(half) * np.log(10000.0) / half)
        enc = np.concatenate([np.sin(tau[:, None] * f), np.cos(tau[:, None] * f)], axis=-1)
        u = self.linear("expert.act_enc.w1", x)
        enc = np.broadcast_to(enc[:, None, :], (b, horizon, big_d))
        u = silu(self.linear("expert.act_enc.w2", np.concatenate([u, enc], axis=-1)))
        u = self.linear("expert.act_enc.w3", u) + self.t("expert.pos_embed.weight")[:horizon]
        xs = np.concatenate([st, u], axis=1)
        g = np.exp(-np.log(10000.0) * np.arange(128) / 127.0)
        te = np.concatenate([np.cos(tau[:, None] * g), np.sin(tau[:, None] * g)], axis=-1)
        temb = self.linear("expert.time.linear_2", silu(self.linear("expert.time.linear_1", te)))
        for i in range(self.c["expert_layers"]):
            p = f"expert.blocks.{i}"
            mod = self.linear(p + ".norm1.linear", silu(temb))
            scale, shift = mod[:, :big_d], mod[:, big_d:]
            y = ln0(xs) * (1 + scale[:, None, :]) + shift[:, None, :]
            kv = e if i % 2 == 0 else y
            q = self.linear(p + ".attn.to_q", y)
            k = self.linear(p + ".attn.to_k", kv)
            v = self.linear(p + ".attn.to_v", kv)
            xs = xs + self.linear(p + ".attn.to_out", mha(q, k, v, heads))
            xs = xs + self.mlp(p + ".ff", ln0(xs))
        mod = self.linear("expert.out.proj_1", silu(temb))
        shift, scale = mod[:, :big_d], mod[:, big_d:]
        xs = ln0(xs, 1e-6) * (1 + scale[:, None, :]) + shift[:, None, :]
        xs = self.linear("expert.out.proj_2", xs)
        return self.linear("expert.dec.fc2", relu(self.linear("expert.dec.fc1", xs[:, 1:, :])))

    def loss(self, m, a, l, s, actions, t, noise):
        """POLICY-SPEC's flow-matching objective: (loss, x_t, v)."""
        t = t.astype(np.float64)
        tau = np.floor(1000.0 * t)
        x_t = (1.0 - t)[:, None, None] * noise + t[:, None, None] * actions
        e, _ = self.context(m, a, l, s)
        v = self.velocity(e, s, x_t, tau)
        return float(np.mean((v - (actions - noise)) ** 2)), x_t, v

    def sample(self, e, s, noise, steps=4):
        x = noise
        for k in range(steps):
            tau = np.full(noise.shape[0], (1000 * k) // steps, dtype=np.int64)
            x = x + self.velocity(e, s, x, tau) / steps
        return x


def ln0(x, eps=1e-5):
    mean = x.mean(axis=-1, keepdims=True)
    var = ((x - mean) ** 2).mean(axis=-1, keepdims=True)
    return (x - mean) / np.sqrt(var + eps)


def gelu_tanh(x):
    return 0.5 * x * (1.0 + np.tanh(np.sqrt(2.0 / np.pi) * (x + 0.044715 * x ** 3)))


def relu(x):
    return np.maximum(x, 0.0)


def sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


def silu(x):
    return x * sigmoid(x)


def softmax(x, axis=-1):
    z = np.exp(x - x.max(axis=axis, keepdims=True))
    return z / z.sum(axis=axis, keepdims=True)


def rope_tables(n, cols, width):
    half, quarter = width // 2, width // 4
    cos = np.zeros((n, width))
    sin = np.zeros((n, width))
    for i in range(n):
        row, col = i // cols, i % cols
        for j in range(quarter):
            freq = 100.0 ** (-j / quarter)
            for base, pos in ((0, row), (half, col)):
                for off in (j, j + quarter):
                    cos[i, base + off] = np.cos(pos * freq)
                    sin[i, base + off] = np.sin(pos * freq)
    return cos, sin


def apply_rope(x, cos, sin):
    q = x.shape[-1] // 4
    a, b, c, d = x[..., :q], x[..., q:2 * q], x[..., 2 * q:3 * q], x[..., 3 * q:]
    rotated = np.concatenate([-b, a, -d, c], axis=-1)
    return x * cos + rotated * sin


def mha(q, k, v, heads, rope=None):
    b, tq, width = q.shape
    tk = k.shape[1]
    w = width // heads
    qh = q.reshape(b, tq, heads, w).transpose(0, 2, 1, 3)
    kh = k.reshape(b, tk, heads, w).transpose(0, 2, 1, 3)
    vh = v.reshape(b, tk, heads, w).transpose(0, 2, 1, 3)
    if rope is not None:
        qh, kh = apply_rope(qh, *rope), apply_rope(kh, *rope)
    att = softmax(qh @ kh.transpose(0, 1, 3, 2) / np.sqrt(w))
    return (att @ vh).transpose(0, 2, 1, 3).reshape(b, tq, width)


def preset_config(variant, preset):
    d, n_h, d_s, d_h, d_r, big_d, n_e, n_l = PRESETS[preset]
    return {"variant": variant, "token_width": d, "cvat_heads": n_h, "segment_width": d_s,
            "condition_width": d_h, "router_width": d_r, "expert_width": big_d,
            "expert_heads": n_e, "expert_layers": n_l, "horizon": 30, "action_dim": 33,
            "history": 6, "state_dim": 37, "stereo_layers": 2, "token_grid": [15, 20],
            "groups": [{"name": str(i), "state_indices": g} for i, g in enumerate(DEFAULT_GROUPS)]}


def cmd_eval(args):
    weights, meta = read_safetensors(args.weights)
    if args.variant and args.preset:
        config = preset_config(args.variant, args.preset)
    elif "eatr.network" in meta:
        config = json.loads(meta["eatr.network"])
    else:
        sys.exit(f"{args.weights}: no `eatr.network` metadata; give --variant and --preset")
    inputs, _ = read_safetensors(args.inputs)
    f = {k: v.astype(np.float64) if v.dtype != np.int64 else v for k, v in inputs.items()}
    net = Net(weights, config)
    e, out = net.context(f["M"], f["A"], f["L"], f["S"])
    out["v"] = net.velocity(e, f["S"], f["x"], f["tau"])
    out["chunk"] = net.sample(e, f["S"], f["noise"])
    write_safetensors(args.out, {k: v.astype(np.float32) for k, v in out.items()})


def network_config(args, meta):
    if args.variant and args.preset:
        return preset_config(args.variant, args.preset)
    if "eatr.network" in meta:
        return json.loads(meta["eatr.network"])
    sys.exit(f"{args.weights}: no `eatr.network` metadata; give --variant and --preset")


def objective_inputs(path):
    inputs, _ = read_safetensors(path)
    return [inputs[k].astype(np.float64) for k in ("M", "A", "L", "S", "actions", "t", "noise")]


def cmd_loss(args):
    weights, meta = read_safetensors(args.weights)
    net = Net(weights, network_config(args, meta))
    loss, x_t, v = net.loss(*objective_inputs(args.inputs))
    write_safetensors(args.out, {"loss": np.array([loss], dtype=np.float32),
                                 "x_t": x_t.astype(np.float32), "v": v.astype(np.float32)})


def cmd_gradcheck(args):
    """Every trainable tensor (every float tensor but norm.*) must have a gradient in G that
    agrees with central differences: along a random unit direction d, (L(w + eps d) -
    L(w - eps d)) / 2 eps against <G, d>; and at the `--elements` largest |G| entries."""
    weights, meta = read_safetensors(args.weights)
    grads, _ = read_safetensors(args.grads)
    net = Net(weights, network_config(args, meta))
    inputs = objective_inputs(args.inputs)
    net.loss(*inputs)  # fills net.read: the tensors this variant's objective depends on
    rng = np.random.default_rng(args.seed)
    trainable = sorted(n for n in net.w if not n.startswith("norm.") and n in grads)
    missing = sorted(n for n in net.w if not n.startswith("norm.") and n not in grads
                     and n in net.read)
    extra = sorted(set(grads) - set(net.w))
    failed = bool(missing or extra)
    for n in missing:
        print(f"{n}: no gradient in {args.grads}")
    for n in extra:
        print(f"{n}: a gradient for a tensor the weights do not have")
    eps = args.eps

    def loss_with(name, delta):
        original = net.w[name]
        net.w[name] = original + delta
        try:
            return net.loss(*inputs)[0]
        finally:
            net.w[name] = original

    def bound(fd, scale):
        # f32 gradients against a float64 difference: relative to the tensor's gradient
        # scale, so a near-zero directional derivative is not held to a relative bound; atol
        # is above the difference's own rounding (|L| 1e-16 / eps).
        return args.rtol * max(abs(fd), scale) + args.atol

    def agree(fd, an, scale):
        return abs(fd - an) <= bound(fd, scale)

    worst = 0.0
    for name in trainable:
        g = grads[name].astype(np.float64)
        if g.shape != net.w[name].shape:
            print(f"{name}: gradient shape {list(g.shape)}, tensor {list(net.w[name].shape)}")
            failed = True
            continue
        d = rng.standard_normal(g.shape)
        d /= np.linalg.norm(d)
        fd = (loss_with(name, eps * d) - loss_with(name, -eps * d)) / (2 * eps)
        an = float(np.sum(g * d))
        scale = float(np.linalg.norm(g)) / np.sqrt(g.size)
        ok = agree(fd, an, scale)
        worst = max(worst, abs(fd - an) / bound(fd, scale))
        checks = [("direction", fd, an, ok)]
        for flat in np.argsort(-np.abs(g).ravel())[:args.elements]:
            e = np.zeros(g.size)
            e[flat] = eps
            e = e.reshape(g.shape)
            fd_e = (loss_with(name, e) - loss_with(name, -e)) / (2 * eps)
            an_e = float(g.ravel()[flat])
            ok_e = agree(fd_e, an_e, float(np.abs(g).max()))
            worst = max(worst, abs(fd_e - an_e) / bound(fd_e, float(np.abs(g).max())))
            checks.append((f"[{flat}]", fd_e, an_e, ok_e))
        bad = [c for c in checks if not c[3]]
        failed |= bool(bad)
        if bad or args.verbose:
            for what, f_, a_, ok_ in checks:
                print(f"{name} {what}: finite difference {f_:.6e} gradient {a_:.6e} "
                      f"{'ok' if ok_ else 'FAIL'}")
    print(f"{len(trainable)} tensors checked; worst difference {worst:.3f} of its bound "
          f"(rtol {args.rtol:g} of the gradient's scale + atol {args.atol:g}; above 1 fails)")
    sys.exit(1 if failed else 0)


def cmd_inputs(args):
    d = PRESETS[args.preset][0]
    rng = np.random.default_rng(args.seed)
    b = args.batch
    tensors = {
        "M": rng.standard_normal((b, args.tokens, d)),
        "A": rng.standard_normal((b, args.tokens, d)),
        "L": rng.standard_normal((b, args.text_tokens, d)),
        "S": rng.standard_normal((b, 6, 37)),
        "x": rng.standard_normal((b, 30, 33)),
        "noise": rng.standard_normal((b, 30, 33)),
    }
    if args.objective:
        tensors["actions"] = rng.standard_normal((b, 30, 33))
        # One t on a bucket edge (0.25: tau 250), the rest drawn like training's.
        t = 0.999 * (1.0 - rng.uniform(size=b) ** (1 / 1.5))
        t[0] = 0.25
        tensors["t"] = t
    tensors = {k: v.astype(np.float32) for k, v in tensors.items()}
    tensors["tau"] = rng.integers(0, 1000, size=b).astype(np.int64)
    write_safetensors(args.out, tensors)


def cmd_rewrite(args):
    """The same tensor names and shapes with new random values and no eatr metadata: a
    weights file as another implementation of POLICY-SPEC would write it."""
    weights, _ = read_safetensors(args.weights)
    rng = np.random.default_rng(args.seed)
    out = {}
    for name, value in weights.items():
        if name.endswith(".weight") and value.ndim == 1 and ("ln" in name or "norm" in name):
            fresh = 1.0 + 0.1 * rng.standard_normal(value.shape)
        else:
            fresh = rng.uniform(-1.0, 1.0, value.shape) / np.sqrt(max(value.shape[-1], 1))
        out[name] = fresh.astype(np.float32)
    write_safetensors(args.out, out)


def cmd_compare(args):
    ref, _ = read_safetensors(args.reference)
    cand, _ = read_safetensors(args.candidate)
    worst = 0.0
    failed = False
    for name in sorted(ref):
        if name not in cand:
            print(f"{name}: missing from {args.candidate}")
            failed = True
            continue
        if ref[name].shape != cand[name].shape:
            print(f"{name}: shape {cand[name].shape}, reference {ref[name].shape}")
            failed = True
            continue
        diff = float(np.max(np.abs(ref[name].astype(np.float64) - cand[name].astype(np.float64))))
        worst = max(worst, diff)
        verdict = "ok" if diff <= args.tolerance else "FAIL"
        failed |= diff > args.tolerance
        print(f"{name}: shape {list(ref[name].shape)} max|diff| {diff:.3e} {verdict}")
    extra = sorted(set(cand) - set(ref))
    if extra:
        print(f"outputs the reference does not have: {extra}")
        failed = True
    print(f"worst {worst:.3e} (tolerance {args.tolerance:g})")
    sys.exit(1 if failed else 0)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    e = sub.add_parser("eval")
    e.add_argument("--weights", required=True)
    e.add_argument("--inputs", required=True)
    e.add_argument("--out", required=True)
    e.add_argument("--variant")
    e.add_argument("--preset")
    i = sub.add_parser("inputs")
    i.add_argument("--out", required=True)
    i.add_argument("--batch", type=int, default=2)
    i.add_argument("--tokens", type=int, default=12)
    i.add_argument("--text-tokens", type=int, default=5)
    i.add_argument("--seed", type=int, default=0)
    i.add_argument("--preset", default="tiny")
    i.add_argument("--objective", action="store_true",
                   help="also write actions (B,30,33), t (B) f32 and noise for `loss`")
    lo = sub.add_parser("loss")
    lo.add_argument("--weights", required=True)
    lo.add_argument("--inputs", required=True)
    lo.add_argument("--out", required=True)
    lo.add_argument("--variant")
    lo.add_argument("--preset")
    gc = sub.add_parser("gradcheck")
    gc.add_argument("--weights", required=True)
    gc.add_argument("--inputs", required=True)
    gc.add_argument("--grads", required=True)
    gc.add_argument("--variant")
    gc.add_argument("--preset")
    gc.add_argument("--eps", type=float, default=1e-6)
    gc.add_argument("--rtol", type=float, default=1e-3)
    gc.add_argument("--atol", type=float, default=1e-9)
    gc.add_argument("--elements", type=int, default=2)
    gc.add_argument("--seed", type=int, default=0)
    gc.add_argument("--verbose", action="store_true")
    w = sub.add_parser("rewrite")
    w.add_argument("--weights", required=True)
    w.add_argument("--out", required=True)
    w.add_argument("--seed", type=int, default=0)
    c = sub.add_parser("compare")
    c.add_argument("--reference", required=True)
    c.add_argument("--candidate", required=True)
    c.add_argument("--tolerance", type=float, default=1e-4)
    args = p.parse_args()
    {"eval": cmd_eval, "inputs": cmd_inputs, "compare": cmd_compare,
     "rewrite": cmd_rewrite, "loss": cmd_loss, "gradcheck": cmd_gradcheck}[args.cmd](args)


if __name__ == "__main__":
    main()
