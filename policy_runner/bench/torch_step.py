#!/usr/bin/env python3
"""The PyTorch anchor of `policy_bench`: the same BC-RNN-GMM training step and inference step.

robomimic v0.3.0's low-dim BC-RNN-GMM (2-layer LSTM, hidden 400, GMM with 5 modes, tanh means,
softplus scales + 1e-4, -mean log-likelihood through torch.distributions as robomimic computes
it), Adam lr 1e-3, batch 100, sequence length 10, on random data; and one step of inference at
batch 1 (LSTM state carried, mixture component sampled, scale 1e-4), all on one thread.

    python3 policy_runner/bench/torch_step.py [--threads 1] [--train-steps 15] [--infer-steps 5000]

Prints the figures, then one JSON line with the same field names as `policy_bench`. Needs
Debian's python3-torch with libopenblas0-pthread (reference BLAS is ~16x slower).
"""

import argparse
import json
import os
import statistics
import sys
import time

# One BLAS thread per torch thread (OpenBLAS reads this when torch loads it).
_threads = sys.argv[sys.argv.index("--threads") + 1] if "--threads" in sys.argv else "1"
os.environ.setdefault("OPENBLAS_NUM_THREADS", _threads)
os.environ.setdefault("OMP_NUM_THREADS", _threads)

import torch  # noqa: E402
import torch.distributions as D  # noqa: E402
import torch.nn as nn  # noqa: E402
import torch.nn.functional as F  # noqa: E402


class BcRnnGmm(nn.Module):
    def __init__(self, obs_dim, hidden=400, layers=2, modes=5, action_dim=7, min_std=1e-4):
        super().__init__()
        self.rnn = nn.LSTM(obs_dim, hidden, layers, batch_first=True)
        self.mean = nn.Linear(hidden, modes * action_dim)
        self.scale = nn.Linear(hidden, modes * action_dim)
        self.logits = nn.Linear(hidden, modes)
        self.modes, self.action_dim, self.min_std = modes, action_dim, min_std

    def dist(self, obs, state=None, low_noise=False):
        out, state = self.rnn(obs, state)
        b, t, _ = out.shape
        means = torch.tanh(self.mean(out)).reshape(b, t, self.modes, self.action_dim)
        if low_noise:
            scales = torch.ones_like(means) * 1e-4
        else:
            scales = F.softplus(self.scale(out)).reshape(b, t, self.modes, self.action_dim)
            scales = scales + self.min_std
        logits = self.logits(out)
        comp = D.Independent(D.Normal(loc=means, scale=scales), 1)
        return D.MixtureSameFamily(D.Categorical(logits=logits), comp), state


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--train-steps", type=int, default=15)
    ap.add_argument("--infer-steps", type=int, default=5000)
    ap.add_argument("--obs-dim", type=int, default=30)
    ap.add_argument("--batch", type=int, default=100)
    ap.add_argument("--seq-len", type=int, default=10)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(1)
    net = BcRnnGmm(a.obs_dim)
    params = sum(p.numel() for p in net.parameters())
    opt = torch.optim.Adam(net.parameters(), lr=1e-3, weight_decay=0.0)
    obs = torch.rand(20, a.batch, a.seq_len, a.obs_dim) - 0.5
    act = torch.rand(20, a.batch, a.seq_len, 7) * 1.8 - 0.9

    def step(i):
        d, _ = net.dist(obs[i % 20])
        loss = -d.log_prob(act[i % 20]).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        return loss.item()

    for i in range(2):
        step(i)
    times = []
    cpu0 = time.process_time()
    for i in range(a.train_steps):
        s = time.perf_counter()
        step(i)
        times.append(time.perf_counter() - s)
    cpu_step_s = (time.process_time() - cpu0) / a.train_steps
    step_s = statistics.median(times)
    seq_per_s = a.batch / step_s
    print(f"torch {torch.__version__} train: {params} parameters, batch {a.batch}, T {a.seq_len}, "
          f"{a.threads} threads: median step {step_s * 1e3:.1f} ms = {seq_per_s:.0f} seq/s; "
          f"CPU time per step {cpu_step_s * 1e3:.1f} ms = {a.batch / cpu_step_s:.0f} seq per CPU-second")

    net.eval()
    x = torch.rand(64, 1, 1, a.obs_dim) - 0.5
    lat = []
    cpu1 = time.process_time()
    with torch.no_grad():
        state = None
        for i in range(200 + a.infer_steps):
            s = time.perf_counter()
            if i % a.seq_len == 0:
                state = None  # robomimic resets the RNN state every seq_len steps
            d, state = net.dist(x[i % 64], state, low_noise=True)
            action = d.sample()[0, 0].numpy()
            e = time.perf_counter() - s
            if i >= 200:
                lat.append(e * 1e6)
    infer_cpu_us = (time.process_time() - cpu1) / (200 + a.infer_steps) * 1e6
    lat.sort()
    q = lambda p: lat[round((len(lat) - 1) * p)]  # noqa: E731
    print(f"torch inference: batch 1, {a.threads} threads, {a.infer_steps} steps: "
          f"p50 {q(0.5):.0f} µs, p90 {q(0.9):.0f} µs, p99 {q(0.99):.0f} µs, mean CPU {infer_cpu_us:.0f} µs "
          f"(last action {action[:3]})")
    print(json.dumps({
        "impl": f"torch {torch.__version__}",
        "params": params, "obs_dim": a.obs_dim, "batch": a.batch, "seq_len": a.seq_len,
        "threads": a.threads, "train_step_ms_median": step_s * 1e3,
        "train_seq_per_s": seq_per_s, "train_seq_per_s_per_core": seq_per_s / a.threads,
        "train_cpu_ms_per_step": cpu_step_s * 1e3, "train_seq_per_cpu_s": a.batch / cpu_step_s,
        "infer_us_p50": q(0.5), "infer_us_p90": q(0.9), "infer_us_p99": q(0.99), "infer_us_max": lat[-1],
        "infer_cpu_us_mean": infer_cpu_us,
        "loadavg_1m": os.getloadavg()[0],
    }))


if __name__ == "__main__":
    main()
