#!/usr/bin/env python3
"""Cross-check a policy_runner checkpoint against PyTorch (robomimic's equations).

    python3 policy_runner/bench/torch_check.py DIR/ckpt_<step>.safetensors DEMOS.npz

Loads the safetensors weights (torch's parameter names) into `torch_step.BcRnnGmm`, rebuilds
the validation windows exactly as robomimic's SequenceDataset does (a window at every step of
every `mask/valid` demo, padded past the end with the last frame), computes the GMM negative
log-likelihood with torch.distributions and compares it with the sidecar's `valid_loss` at that
step. Prints both and exits 1 when they differ by more than 1e-4 (relative). Needs python3-torch
and numpy.
"""

import json
import struct
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).parent))
from torch_step import BcRnnGmm  # noqa: E402


def read_safetensors(path):
    raw = Path(path).read_bytes()
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8:8 + n])
    out = {}
    for name, info in header.items():
        if name == "__metadata__":
            continue
        a, b = info["data_offsets"]
        assert info["dtype"] == "F32", name
        out[name] = torch.from_numpy(
            np.frombuffer(raw[8 + n + a:8 + n + b], dtype="<f4").reshape(info["shape"]).copy())
    return out


def main():
    ckpt, data = sys.argv[1], sys.argv[2]
    meta = json.loads(Path(ckpt).with_suffix(".json").read_text())
    if meta["train"].get("trim_idle_start"):
        print("note: the run dropped leading idle samples (train.trim_idle_start); this script "
              "keeps them, so the windows and the loss differ", file=sys.stderr)
    m = meta["model"]
    w = read_safetensors(ckpt)
    net = BcRnnGmm(m["obs_dim"], m["hidden"], m["layers"], m["modes"], m["action_dim"], m["min_std"])
    state = {k.replace("decoder.", ""): v for k, v in w.items()}
    net.load_state_dict(state)
    z = np.load(data)
    keys = [k["name"] for k in meta["obs_keys"]]
    T = m["seq_len"]
    obs_w, act_w = [], []
    for demo in z["mask/valid"]:
        demo = demo.decode() if isinstance(demo, bytes) else str(demo)
        o = np.concatenate([z[f"data/{demo}/obs/{k}"].reshape(len(z[f"data/{demo}/actions"]), -1)
                            for k in keys], axis=1).astype(np.float32)
        a = z[f"data/{demo}/actions"].astype(np.float32)
        n = len(a)
        for s in range(n):
            idx = np.minimum(np.arange(s, s + T), n - 1)
            obs_w.append(o[idx])
            act_w.append(a[idx])
    obs = torch.from_numpy(np.stack(obs_w))
    act = torch.from_numpy(np.stack(act_w))
    with torch.no_grad():
        d, _ = net.dist(obs)
        loss = -d.log_prob(act).mean().item()
    ours = [r["valid_loss"] for r in meta["losses"] if r["step"] == meta["step"]][0]
    rel = abs(loss - ours) / max(abs(ours), 1e-9)
    print(f"valid loss at step {meta['step']}: policy_runner {ours:.6f}, torch {loss:.6f} "
          f"(relative difference {rel:.2e}, {len(obs_w)} windows)")
    print(json.dumps({"step": meta["step"], "ours": ours, "torch": loss, "relative": rel}))
    sys.exit(0 if rel < 1e-4 else 1)


if __name__ == "__main__":
    main()
