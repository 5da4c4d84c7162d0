#!/usr/bin/env python3
"""The `eatr` variant of POLICY-SPEC in PyTorch on the CPU: the side-by-side baseline of
`eatrctl model bench` (BENCHMARKS.md, "The EATR-Stereo network").

It loads the same weights file (`eatrctl model init --variant eatr --preset P --out W`),
checks that its chunk matches `eatrctl model eval` on an inputs file (so both time the same
network), then times full policy steps exactly as `eatrctl model bench` does: the frozen
patch encoder on two 240x320 views (a fixed random projection, as the seeded backbone), CVAT,
the body-segmented router, the context and 4 Euler steps of the expert.

Needs PyTorch from PyPI (not part of CI):
    python3 -m venv /tmp/torchenv && /tmp/torchenv/bin/pip install torch numpy
    /tmp/torchenv/bin/python tools/bench/policy_torch.py --weights W --threads 2 \
        [--inputs I --candle O]   # parity check against `eatrctl model eval`
"""
import argparse
import json
import math
import os
import sys
import time

import numpy as np
import torch
import torch.nn.functional as F

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "reference"))
from eatr_ref import read_safetensors  # noqa: E402


class Eatr:
    def __init__(self, weights, config):
        self.w = {k: torch.from_numpy(np.array(v, dtype=np.float32)) for k, v in weights.items()
                  if v.dtype != np.int64}
        self.c = config
        self.groups = [torch.tensor(g["state_indices"]) for g in config["groups"]]
        self.time_cache = {}

    def lin(self, name, x):
        return F.linear(x, self.w[name + ".weight"], self.w[name + ".bias"])

    def ln(self, name, x, eps=1e-5):
        return F.layer_norm(x, x.shape[-1:], self.w[name + ".weight"], self.w[name + ".bias"], eps)

    def mlp(self, name, x):
        return self.lin(name + ".fc2", F.gelu(self.lin(name + ".fc1", x), approximate="tanh"))

    @staticmethod
    def attn(q, k, v, heads):
        b, tq, width = q.shape
        tk = k.shape[1]
        w = width // heads
        q = q.view(b, tq, heads, w).transpose(1, 2)
        k = k.view(b, tk, heads, w).transpose(1, 2)
        v = v.view(b, tk, heads, w).transpose(1, 2)
        return F.scaled_dot_product_attention(q, k, v).transpose(1, 2).reshape(b, tq, width)

    def context(self, m, a, l, s):
        heads = self.c["cvat_heads"]
        mq, akv = self.ln("cvat.ln_q", m), self.ln("cvat.ln_kv", a)
        c0 = self.lin("cvat.attn.o", self.attn(self.lin("cvat.attn.q", mq), self.lin("cvat.attn.k", akv),
                                               self.lin("cvat.attn.v", akv), heads))
        c = c0 + self.mlp("cvat.ff", self.ln("cvat.ln_ff", c0))
        b = s.shape[0]
        zs = []
        for g, idx in enumerate(self.groups):
            x = s[:, :, idx].reshape(b, -1)
            zs.append(self.mlp(f"seg.groups.{g}.mlp", self.ln(f"seg.groups.{g}.ln", x))
                      + self.w["seg.type_embed.weight"][g])
        z = torch.stack(zs, 1)
        alpha = torch.softmax(self.lin("seg.attn", z), dim=1)
        h = self.mlp("seg.fuse", torch.cat([(alpha * z).sum(1), z.mean(1)], -1))
        mb, cb = self.ln("router.ln_m", m), self.ln("router.ln_c", c)
        q = torch.cat([mb, cb, (mb - cb).abs(), mb * cb, h[:, None, :].expand(-1, m.shape[1], -1)], -1)
        r = torch.sigmoid(self.mlp("router.mlp", q))[..., 0]
        e = self.ln("ctx.ln", torch.cat([l, m, r[..., None] * c], 1))
        heads_e = self.c["expert_heads"]
        kv = {}
        for i in range(0, self.c["expert_layers"], 2):
            p = f"expert.blocks.{i}.attn"
            kv[i] = (self.lin(p + ".to_k", e), self.lin(p + ".to_v", e))
        st = self.lin("expert.state_enc.fc2", F.relu(self.lin("expert.state_enc.fc1", s.reshape(b, -1))))
        return {"c": c, "r": r, "h": h, "kv": kv, "st": st[:, None, :], "heads": heads_e}

    def time_conditioning(self, tau):
        # The adaptive LayerNorms' scales and shifts depend on the time bucket only; cached
        # per bucket as eatr-policy computes them once at load, so both time the same work.
        key = tuple(tau.tolist())
        if key not in self.time_cache:
            g = torch.exp(-math.log(10000.0) * torch.arange(128) / 127.0)
            te = torch.cat([torch.cos(tau[:, None] * g), torch.sin(tau[:, None] * g)], -1)
            temb = F.silu(self.lin("expert.time.linear_2", F.silu(self.lin("expert.time.linear_1", te))))
            blocks = [self.lin(f"expert.blocks.{i}.norm1.linear", temb).chunk(2, -1)
                      for i in range(self.c["expert_layers"])]
            self.time_cache[key] = (blocks, self.lin("expert.out.proj_1", temb).chunk(2, -1))
        return self.time_cache[key]

    def velocity(self, ctx, x, tau):
        big_d = self.c["expert_width"]
        b, horizon, _ = x.shape
        tau = tau.float()
        half = big_d // 2
        f = torch.exp(-torch.arange(half) * math.log(10000.0) / half)
        enc = torch.cat([torch.sin(tau[:, None] * f), torch.cos(tau[:, None] * f)], -1)
        u = self.lin("expert.act_enc.w1", x)
        u = F.silu(self.lin("expert.act_enc.w2", torch.cat([u, enc[:, None, :].expand(-1, horizon, -1)], -1)))
        u = self.lin("expert.act_enc.w3", u) + self.w["expert.pos_embed.weight"][:horizon]
        xs = torch.cat([ctx["st"], u], 1)
        blocks_mod, out_mod = self.time_conditioning(tau)
        for i in range(self.c["expert_layers"]):
            p = f"expert.blocks.{i}"
            scale, shift = blocks_mod[i]
            y = F.layer_norm(xs, (big_d,)) * (1 + scale[:, None]) + shift[:, None]
            q = self.lin(p + ".attn.to_q", y)
            if i % 2 == 0:
                k, v = ctx["kv"][i]
            else:
                k, v = self.lin(p + ".attn.to_k", y), self.lin(p + ".attn.to_v", y)
            xs = xs + self.lin(p + ".attn.to_out", self.attn(q, k, v, ctx["heads"]))
            xs = xs + self.mlp(p + ".ff", F.layer_norm(xs, (big_d,)))
        shift, scale = out_mod
        xs = F.layer_norm(xs, (big_d,), eps=1e-6) * (1 + scale[:, None]) + shift[:, None]
        xs = self.lin("expert.out.proj_2", xs)
        return self.lin("expert.dec.fc2", F.relu(self.lin("expert.dec.fc1", xs[:, 1:])))

    def sample(self, ctx, noise, steps=4):
        x = noise
        for k in range(steps):
            tau = torch.full((noise.shape[0],), (1000 * k) // steps)
            x = x + self.velocity(ctx, x, tau) / steps
        return x


def patch_tokens(image, projection, patch=16):
    # image (3, H, W) in [-0.5, 0.5] -> (1, N, d); the same work as the seeded backbone.
    cols = F.unfold(image[None], kernel_size=patch, stride=patch)  # (1, 3 p^2, N)
    return cols.transpose(1, 2) @ projection


def pick_from(sorted_ms, q):
    return sorted_ms[min(len(sorted_ms) - 1, round((len(sorted_ms) - 1) * q))]


def vm_steal_ticks():
    # The machine's steal time (all CPUs) in clock ticks, as `eatrctl model bench` reads it.
    try:
        with open("/proc/stat") as f:
            return int(f.readline().split()[8])
    except (OSError, IndexError, ValueError):
        return None


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--weights", required=True)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--warmup", type=int, default=20)
    p.add_argument("--inputs", help="an inputs file of `eatrctl model eval`, for a parity check")
    p.add_argument("--candle", help="the output `eatrctl model eval` wrote for --inputs")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    weights, meta = read_safetensors(args.weights)
    config = json.loads(meta["eatr.network"])
    if config["variant"] != "eatr":
        sys.exit("this baseline implements the eatr variant only")
    net = Eatr(weights, config)
    with torch.inference_mode():
        if args.inputs and args.candle:
            inputs, _ = read_safetensors(args.inputs)
            t = {k: torch.from_numpy(np.array(v)) for k, v in inputs.items()}
            ctx = net.context(t["M"], t["A"], t["L"], t["S"])
            chunk = net.sample(ctx, t["noise"]).numpy()
            ref, _ = read_safetensors(args.candle)
            diff = float(np.abs(chunk - ref["chunk"]).max())
            print(f"parity: max |chunk(torch) - chunk(candle)| = {diff:.2e}")
            if diff > 1e-4:
                sys.exit("the PyTorch network does not match eatr-policy")
        d = config["token_width"]
        projection = torch.randn(3 * 16 * 16, d) / math.sqrt(3 * 16 * 16)
        left = torch.rand(3, 240, 320) - 0.5
        right = torch.rand(3, 240, 320) - 0.5
        l = torch.randn(1, 11, d)
        s = torch.zeros(1, config["history"], config["state_dim"])
        times, unstolen, stolen_steps, steal_ticks = [], [], 0, 0
        for i in range(args.warmup + args.steps):
            steal_before = vm_steal_ticks()
            start = time.perf_counter()
            m = patch_tokens(left, projection)
            a = patch_tokens(right, projection)
            ctx = net.context(m, a, l, s)
            net.sample(ctx, torch.randn(1, config["horizon"], config["action_dim"]))
            if i >= args.warmup:
                elapsed = (time.perf_counter() - start) * 1e3
                times.append(elapsed)
                steal_after = vm_steal_ticks()
                if steal_before is not None and steal_after is not None and steal_after > steal_before:
                    stolen_steps += 1
                    steal_ticks += steal_after - steal_before
                else:
                    unstolen.append(elapsed)
    times.sort()
    unstolen.sort()
    pick = lambda q: pick_from(times, q)
    print(json.dumps({"torch": torch.__version__, "threads": args.threads, "preset": config.get("preset"),
                      "steps": args.steps, "p50_ms": round(pick(0.5), 2), "p99_ms": round(pick(0.99), 2),
                      "max_ms": round(times[-1], 2), "mean_ms": round(sum(times) / len(times), 2),
                      "vm_steal_ms": steal_ticks * 1000 / os.sysconf("SC_CLK_TCK"), "stolen_steps": stolen_steps,
                      "p50_unstolen_ms": round(pick_from(unstolen, 0.5), 2) if unstolen else None,
                      "p99_unstolen_ms": round(pick_from(unstolen, 0.99), 2) if unstolen else None}))


if __name__ == "__main__":
    main()
