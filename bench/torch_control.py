"""PyTorch baseline for `cargo bench -p scr-cli --bench control`: the same single-shooting
problem (the paper's cost, u = u_max sigmoid(raw), u0 fixed, Adam + StepLR) optimised the usual
way, with autograd through the T-step rollout, on the same weights and targets.

usage: torch_control.py WEIGHTS.npz PROBLEM.npz KIND ITERS  (KIND: koopman | von)
prints one JSON line: seconds per iteration, first cost.
"""
import json
import sys
import time

import numpy as np
import torch
import torch.nn.functional as F


def mlp(w, prefix, act):
    layers = []
    i = 0
    while f"{prefix}.{i}.weight" in w:
        layers.append((torch.from_numpy(w[f"{prefix}.{i}.weight"]), torch.from_numpy(w[f"{prefix}.{i}.bias"])))
        i += 2
    def f(x):
        for k, (W, b) in enumerate(layers):
            x = x @ W.T + b
            if k + 1 < len(layers):
                x = act(x)
        return x
    return f


def coupling(raw, ground, scale):
    p = F.softplus(raw)
    p = 0.5 * (p + p.T)
    p = p * (1 - torch.eye(p.shape[0]))
    return (-p + torch.diag(p.sum(1) + F.softplus(ground))) * torch.exp(scale)


def main():
    wfile, pfile, kind, iters = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
    torch.set_num_threads(2)
    w = np.load(wfile)
    pr = np.load(pfile)
    T, L, dt, umax = int(pr["T"]), 10, 0.02, 0.9
    targets = torch.from_numpy(pr["targets"])  # (K, L) waypoint positions, velocities zero
    steps = torch.from_numpy(pr["steps"]).long()  # waypoint state indices
    which = torch.from_numpy(pr["which"]).long()  # (T,) waypoint per state
    s0 = torch.from_numpy(pr["s0"])
    u0 = torch.from_numpy(pr["u0"])
    std = float(pr["latent_std"])
    wq, wdqf, wr, wdu, dumax = (float(pr[k]) for k in ["w_path", "w_terminal_velocity", "w_increment", "w_increment_bound", "max_increment"])
    if kind == "koopman":
        K = torch.from_numpy(w["K"])
        B = mlp(w, "control_to_state", F.gelu)
        def step(z, zd, u):
            x = torch.cat([z, zd]) @ K.T + B(u)
            return x[:L], x[L:]
    else:
        m = {k[len("osc_net."):]: torch.from_numpy(w[k]) for k in w.files if k.startswith("osc_net.")}
        B = mlp({k: w[k] for k in w.files}, "osc_net.control_to_state", lambda x: F.leaky_relu(x, 0.01))
        minv = (F.softplus(m["minv_diag_raw"]).repeat_interleave(2) * torch.exp(m["m_scale"])).reshape(-1)
        Km = coupling(m["k_raw"], m["k_ground_raw"], m["k_scale"])
        D = coupling(m["d_raw"], m["d_ground_raw"], m["d_scale"])
        kz0 = Km @ m["x0"]
        decay = 1.0 / (1.0 + dt * minv * torch.diagonal(D))
        def step(z, zd, u):
            a = minv * (B(u) + kz0 - Km @ z)
            v = (zd + dt * a) * decay
            return z + dt * v, v
    raw0 = torch.logit((u0 / umax).clamp(1e-3, 1 - 1e-3)).repeat(T - 1, 1) + 0.01 * torch.randn(T - 1, u0.shape[0], generator=torch.Generator().manual_seed(0))
    raw = raw0.clone().requires_grad_(True)
    opt = torch.optim.Adam([raw], lr=0.1)
    sched = torch.optim.lr_scheduler.StepLR(opt, 500, 0.1)
    def cost():
        u = torch.cat([u0[None], umax * torch.sigmoid(raw)])
        z, zd = s0[:L], s0[L:]
        zs, zds = [], []
        for t in range(T):
            z, zd = step(z, zd, u[t])
            zs.append(z)
            zds.append(zd)
        Z, ZD = torch.stack(zs), torch.stack(zds)
        path = wq * (((Z - targets[which]) / std) ** 2).mean()
        term = wdqf * ((dt * ZD[-1] / std) ** 2).sum()
        du = u[1:] - u[:-1]
        inc = wr * (du ** 2).mean() + wdu * (torch.relu(du.abs() - dumax) ** 2).mean()
        return path + term + inc
    first = None
    t0 = time.perf_counter()
    for it in range(iters):
        opt.zero_grad()
        c = cost()
        if first is None:
            first = float(c)
        c.backward()
        opt.step()
        sched.step()
    per = (time.perf_counter() - t0) / iters
    print(json.dumps({"seconds_per_iteration": per, "first_cost": first, "torch": torch.__version__}))


if __name__ == "__main__":
    main()
