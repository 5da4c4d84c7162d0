#!/usr/bin/env python3
"""PyTorch training steps of the `eatr` variant of POLICY-SPEC, for the speed comparison with
`eatrctl model train-bench` (BENCHMARKS.md): the same weights file, the same batch (an
inputs file of `eatrctl model loss`: M, A, L, S, actions, t, noise), the same threads, the
same step — flow-matching loss, backward, global-norm clip 1.0, AdamW (0.95, 0.999, wd 1e-5).

    train_torch.py --weights W --inputs I [--steps 20] [--warmup 3] [--threads 2] [--check O] [--fused]

`--fused` takes PyTorch's fused kernels (scaled_dot_product_attention, AdamW(fused=True));
without it the step is composed as POLICY-SPEC writes it.

`--check O` compares the first step's loss with `eatrctl model loss`'s output O, so the two
timed programs are known to compute the same thing. Needs torch (a one-off benchmark
install: `pip install torch`), not part of CI.
"""
import argparse
import json
import math
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "reference"))
import eatr_ref  # noqa: E402  (its safetensors reader and preset table)
import numpy as np  # noqa: E402
import torch  # noqa: E402
import torch.nn.functional as F  # noqa: E402


class Eatr(torch.nn.Module):
    def __init__(self, weights, config, fused=False):
        super().__init__()
        self.c = config
        self.fused = fused
        self.p = torch.nn.ParameterDict()
        self.names = {}
        for name, value in weights.items():
            if name.startswith("norm."):
                continue
            key = name.replace(".", "__")
            self.names[name] = key
            self.p[key] = torch.nn.Parameter(torch.from_numpy(np.array(value, dtype=np.float32)))

    def t(self, name):
        return self.p[self.names[name]]

    def linear(self, name, x):
        return F.linear(x, self.t(name + ".weight"), self.t(name + ".bias"))

    def ln(self, name, x, eps=1e-5):
        return F.layer_norm(x, x.shape[-1:], self.t(name + ".weight"), self.t(name + ".bias"), eps)

    def mlp(self, name, x):
        return self.linear(name + ".fc2", F.gelu(self.linear(name + ".fc1", x), approximate="tanh"))

    def mha(self, q, k, v, heads):
        b, tq, w = q.shape
        tk = k.shape[1]
        q = q.view(b, tq, heads, w // heads).transpose(1, 2)
        k = k.view(b, tk, heads, w // heads).transpose(1, 2)
        v = v.view(b, tk, heads, w // heads).transpose(1, 2)
        if self.fused:
            # PyTorch's own fused attention (flash attention on the CPU, with its backward).
            out = F.scaled_dot_product_attention(q, k, v)
        else:
            att = torch.softmax(q @ k.transpose(-1, -2) / math.sqrt(w // heads), dim=-1)
            out = att @ v
        return out.transpose(1, 2).reshape(b, tq, w)

    def cvat(self, m, a):
        mq, akv = self.ln("cvat.ln_q", m), self.ln("cvat.ln_kv", a)
        c0 = self.linear("cvat.attn.o", self.mha(self.linear("cvat.attn.q", mq), self.linear("cvat.attn.k", akv),
                                                  self.linear("cvat.attn.v", akv), self.c["cvat_heads"]))
        return c0 + self.mlp("cvat.ff", self.ln("cvat.ln_ff", c0))

    def seg(self, s):
        b = s.shape[0]
        zs = []
        for g, group in enumerate(self.c["groups"]):
            x = s[:, :, group["state_indices"]].reshape(b, -1)
            zs.append(self.mlp(f"seg.groups.{g}.mlp", self.ln(f"seg.groups.{g}.ln", x))
                      + self.t("seg.type_embed.weight")[g])
        z = torch.stack(zs, dim=1)
        alpha = torch.softmax(self.linear("seg.attn", z), dim=1)
        return self.mlp("seg.fuse", torch.cat([(alpha * z).sum(1), z.mean(1)], dim=-1))

    def router(self, m, c, h):
        mb, cb = self.ln("router.ln_m", m), self.ln("router.ln_c", c)
        hb = h[:, None, :].expand(mb.shape[0], mb.shape[1], h.shape[-1])
        q = torch.cat([mb, cb, (mb - cb).abs(), mb * cb, hb], dim=-1)
        return torch.sigmoid(self.mlp("router.mlp", q))[..., 0]

    def velocity(self, m, a, l, s, x, tau):
        c = self.cvat(m, a)
        r = self.router(m, c, self.seg(s))
        e = self.ln("ctx.ln", torch.cat([l, m, r[..., None] * c], dim=1))
        big_d, heads = self.c["expert_width"], self.c["expert_heads"]
        b, horizon, _ = x.shape
        st = self.linear("expert.state_enc.fc2", F.relu(self.linear("expert.state_enc.fc1", s.reshape(b, -1))))[:, None]
        half = big_d // 2
        f = torch.exp(-torch.arange(half, dtype=torch.float32) * math.log(10000.0) / half)
        enc = torch.cat([torch.sin(tau[:, None] * f), torch.cos(tau[:, None] * f)], dim=-1)
        u = self.linear("expert.act_enc.w1", x)
        u = F.silu(self.linear("expert.act_enc.w2", torch.cat([u, enc[:, None].expand(b, horizon, big_d)], -1)))
        u = self.linear("expert.act_enc.w3", u) + self.t("expert.pos_embed.weight")[:horizon]
        xs = torch.cat([st, u], dim=1)
        g = torch.exp(-math.log(10000.0) * torch.arange(128, dtype=torch.float32) / 127.0)
        te = torch.cat([torch.cos(tau[:, None] * g), torch.sin(tau[:, None] * g)], dim=-1)
        temb = self.linear("expert.time.linear_2", F.silu(self.linear("expert.time.linear_1", te)))
        for i in range(self.c["expert_layers"]):
            p = f"expert.blocks.{i}"
            mod = self.linear(p + ".norm1.linear", F.silu(temb))
            scale, shift = mod[:, :big_d], mod[:, big_d:]
            y = F.layer_norm(xs, (big_d,), eps=1e-5) * (1 + scale[:, None]) + shift[:, None]
            kv = e if i % 2 == 0 else y
            att = self.mha(self.linear(p + ".attn.to_q", y), self.linear(p + ".attn.to_k", kv),
                           self.linear(p + ".attn.to_v", kv), heads)
            xs = xs + self.linear(p + ".attn.to_out", att)
            xs = xs + self.mlp(p + ".ff", F.layer_norm(xs, (big_d,), eps=1e-5))
        mod = self.linear("expert.out.proj_1", F.silu(temb))
        shift, scale = mod[:, :big_d], mod[:, big_d:]
        xs = F.layer_norm(xs, (big_d,), eps=1e-6) * (1 + scale[:, None]) + shift[:, None]
        xs = self.linear("expert.out.proj_2", xs)
        return self.linear("expert.dec.fc2", F.relu(self.linear("expert.dec.fc1", xs[:, 1:])))

    def loss(self, m, a, l, s, actions, t, noise):
        tau = torch.floor(1000.0 * t.double()).float()
        x_t = (1 - t)[:, None, None] * noise + t[:, None, None] * actions
        v = self.velocity(m, a, l, s, x_t, tau)
        return ((v - (actions - noise)) ** 2).mean()


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--weights", required=True)
    p.add_argument("--inputs", required=True)
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--lr", type=float, default=1e-4)
    p.add_argument("--check")
    p.add_argument("--fused", action="store_true",
                   help="PyTorch's fused kernels: scaled_dot_product_attention and AdamW(fused=True)")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    weights, meta = eatr_ref.read_safetensors(args.weights)
    config = json.loads(meta["eatr.network"])
    if config["variant"] != "eatr":
        sys.exit("only the eatr variant is ported")
    inputs, _ = eatr_ref.read_safetensors(args.inputs)
    batch = [torch.from_numpy(np.array(inputs[k], dtype=np.float32)) for k in ("M", "A", "L", "S", "actions", "t", "noise")]
    net = Eatr(weights, config, fused=args.fused)
    opt = torch.optim.AdamW(net.parameters(), lr=args.lr, betas=(0.95, 0.999), eps=1e-8, weight_decay=1e-5,
                            **({"fused": True} if args.fused else {}))

    def step():
        opt.zero_grad(set_to_none=True)
        loss = net.loss(*batch)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
        opt.step()
        return float(loss.detach())

    first = step()
    if args.check:
        theirs = float(eatr_ref.read_safetensors(args.check)[0]["loss"][0])
        if abs(first - theirs) > 1e-4 * max(1.0, abs(theirs)):
            sys.exit(f"loss {first} differs from eatrctl's {theirs}")
    for _ in range(max(args.warmup - 1, 0)):
        step()
    start = time.perf_counter()
    for _ in range(args.steps):
        step()
    elapsed = time.perf_counter() - start
    print(json.dumps({"impl": "pytorch-fused" if args.fused else "pytorch", "torch": torch.__version__, "threads": args.threads,
                      "batch": int(batch[0].shape[0]), "steps": args.steps,
                      "steps_per_s": args.steps / elapsed, "ms_per_step": 1e3 * elapsed / args.steps,
                      "first_loss": first}))


if __name__ == "__main__":
    main()
