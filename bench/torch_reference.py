"""PyTorch reference of aerodm's denoiser, for `aerodm bench model` (issue: a fast denoiser on CPU).

Not part of the product: it measures the same network side by side and checks equality of outputs on
shared weights. Install with `bench/setup_torch.sh` (a virtual environment under ~/.cache). The
architecture is the one in DESIGN.md ("The denoiser"); parameter names are the candle VarBuilder's.

Usage:
  python bench/torch_reference.py time [--d 256 --layers 4 --heads 4 --ff 1024] [--threads 2]
  python bench/torch_reference.py check DIR   # after `aerodm bench model --export-check DIR`
"""
import argparse, json, math, sys, time

import torch
import torch.nn as nn
import torch.nn.functional as F

FRAME, HIST, HORIZON, ACTIONS = 10, 5, 60, 5


def sinusoid(t, d):
    half = d // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float32) / half)
    a = t.float()[:, None] * freqs[None]
    return torch.cat([torch.cos(a), torch.sin(a)], dim=-1)


class Mlp(nn.Module):
    def __init__(self, i, d):
        super().__init__()
        self.fc1, self.fc2 = nn.Linear(i, d), nn.Linear(d, d)

    def forward(self, x):
        return self.fc2(F.silu(self.fc1(x)))


class Block(nn.Module):
    def __init__(self, d, h, ff):
        super().__init__()
        self.h = h
        self.ln1, self.ln2, self.ln3 = nn.LayerNorm(d), nn.LayerNorm(d), nn.LayerNorm(d)
        self.qkv, self.out = nn.Linear(d, 3 * d), nn.Linear(d, d)
        self.cq, self.ckv, self.cout = nn.Linear(d, d), nn.Linear(d, 2 * d), nn.Linear(d, d)
        self.fc1, self.fc2 = nn.Linear(d, ff), nn.Linear(ff, d)

    def heads(self, x):
        b, n, d = x.shape
        return x.view(b, n, self.h, d // self.h).transpose(1, 2)

    def attend(self, q, k, v):
        y = F.scaled_dot_product_attention(self.heads(q), self.heads(k), self.heads(v))
        b, h, n, dh = y.shape
        return y.transpose(1, 2).reshape(b, n, h * dh)

    def forward(self, x, c):
        q, k, v = self.qkv(self.ln1(x)).chunk(3, dim=-1)
        x = x + self.out(self.attend(q, k, v))
        ck, cv = self.ckv(c).chunk(2, dim=-1)
        x = x + self.cout(self.attend(self.cq(self.ln2(x)), ck, cv))
        return x + self.fc2(F.gelu(self.fc1(self.ln3(x))))


class Denoiser(nn.Module):
    def __init__(self, d=256, layers=4, heads=4, ff=1024):
        super().__init__()
        self.d = d
        self.input = nn.Linear(FRAME, d)
        self.pos = nn.Parameter(torch.randn(HIST + HORIZON, d) * 0.02)
        self.time = Mlp(d, d)
        self.target = Mlp(3, d)
        self.target_none = nn.Parameter(torch.zeros(d))
        self.action_embed = nn.Embedding(ACTIONS + 1, d)
        self.action = Mlp(d, d)
        self.layers = nn.ModuleList([Block(d, heads, ff) for _ in range(layers)])
        self.final_ln = nn.LayerNorm(d)
        self.output = nn.Linear(d, FRAME)

    def forward(self, history, noisy, t, target, target_mask, action):
        x = self.input(torch.cat([history, noisy], dim=1)) + self.pos
        pt = self.target(target)
        pt = torch.where(target_mask[:, None] > 0.5, pt, self.target_none.expand_as(pt))
        c = torch.stack([self.time(sinusoid(t, self.d)), pt, self.action(self.action_embed(action))], dim=1)
        for blk in self.layers:
            x = blk(x, c)
        return self.output(self.final_ln(x[:, HIST:]))


def inputs(b, gen):
    return (torch.randn(b, HIST, FRAME, generator=gen), torch.randn(b, HORIZON, FRAME, generator=gen),
            torch.randint(0, 30, (b,), generator=gen), torch.randn(b, 3, generator=gen),
            torch.ones(b), torch.randint(0, ACTIONS + 1, (b,), generator=gen))


def timed(f, min_s, min_runs=3):
    f()
    runs, start = 0, time.perf_counter()
    while runs < min_runs or time.perf_counter() - start < min_s:
        f()
        runs += 1
    return (time.perf_counter() - start) / runs


def time_all(args):
    torch.set_num_threads(args.threads)
    gen = torch.Generator().manual_seed(0)
    m = Denoiser(args.d, args.layers, args.heads, args.ff)
    out = {"torch": torch.__version__, "threads": args.threads, "d": args.d, "layers": args.layers,
           "heads": args.heads, "ff": args.ff, "params": sum(p.numel() for p in m.parameters())}
    with torch.no_grad():
        for b in args.batches:
            x = inputs(b, gen)
            out[f"forward_b{b}_s"] = timed(lambda: m(*x), args.min_seconds)
    x = list(inputs(args.grad_batch, gen))

    def grad():
        noisy = x[1].clone().requires_grad_(True)
        y = m(x[0], noisy, *x[2:])
        (g,) = torch.autograd.grad(y.square().sum(), noisy)
        return g
    out[f"input_grad_b{args.grad_batch}_s"] = timed(grad, args.min_seconds)
    opt = torch.optim.AdamW(m.parameters(), lr=1e-4)
    xb = inputs(args.train_batch, gen)
    clean = torch.randn(args.train_batch, HORIZON, FRAME, generator=gen)

    def step():
        opt.zero_grad(set_to_none=True)
        y = m(*xb)
        loss = (y - clean).square().mean() + ((y[:, 1:] - y[:, :-1]) - (clean[:, 1:] - clean[:, :-1])).square().mean()
        loss.backward()
        opt.step()
    out[f"train_step_b{args.train_batch}_s"] = timed(step, args.min_seconds)
    out["train_samples_per_s"] = args.train_batch / out[f"train_step_b{args.train_batch}_s"]
    print(json.dumps(out))


def check(args):
    from safetensors.torch import load_file
    w = load_file(f"{args.dir}/weights.safetensors")
    x = load_file(f"{args.dir}/inputs.safetensors")
    want = load_file(f"{args.dir}/outputs.safetensors")["output"]
    d = w["pos"].shape[1]
    layers = len({k.split(".")[1] for k in w if k.startswith("layers.")})
    ff = w["layers.0.fc1.weight"].shape[0]
    m = Denoiser(d, layers, args.heads, ff)
    m.load_state_dict(w, strict=True)
    with torch.no_grad():
        got = m(x["history"], x["noisy"], x["t"].long(), x["target"], x["target_mask"], x["action"].long())
    diff = (got - want).abs().max().item()
    print(json.dumps({"max_abs_difference": diff, "max_abs_output": want.abs().max().item(), "batch": want.shape[0]}))
    return diff


def main():
    p = argparse.ArgumentParser()
    sub = p.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("time")
    for k, v in (("d", 256), ("layers", 4), ("heads", 4), ("ff", 1024), ("threads", 2), ("train_batch", 256)):
        t.add_argument(f"--{k.replace('_', '-')}", type=int, default=v)
    t.add_argument("--batches", type=lambda s: [int(b) for b in s.split(",")], default=[1, 64, 500])
    t.add_argument("--grad-batch", type=int, default=500)
    t.add_argument("--min-seconds", type=float, default=1.0)
    c = sub.add_parser("check")
    c.add_argument("dir")
    c.add_argument("--heads", type=int, default=4)
    a = p.parse_args()
    if a.cmd == "time":
        time_all(a)
    else:
        sys.exit(0 if check(a) < 1e-4 else 1)


if __name__ == "__main__":
    main()
