"""PyTorch baseline for `cargo bench -p scr-cli --bench train`: one VON training step
(batch 32, horizon 10) with the control paper's losses (as in the authors' code), written the way the
authors' code is (nn.Sequential encoder, broadcasting ABCD from torch_models.py, forward-mode
AD for the encoder and attention JVPs, AdamW with parameter groups, clip_grad_norm_), loaded
with the very weights of our model and run on the same batch on this CPU.

usage: torch_train.py WEIGHTS.npz BATCH.npz   (prints one JSON line)
"""
import json
import sys
import time

import numpy as np
import torch
import torch.autograd.forward_ad as fwAD
import torch.nn as nn
import torch.nn.functional as F

from torch_models import Vae

L, DT, H = 10, 0.02, 10
W = dict(beta=1e-4, lam_o=1.0, lam_z=1.0, lam_steady=1.0, lam_attn=0.005, lam_attn_pos=0.01)


def softplus(x):
    return F.softplus(x)


def coupling(raw, ground, scale):
    n = raw.shape[0]
    p = softplus(raw)
    p = 0.5 * (p + p.T) * (1 - torch.eye(n))
    return (-p + torch.diag(p.sum(1) + softplus(ground))) * torch.exp(scale)


class Von(nn.Module):
    def __init__(self, w):
        super().__init__()
        self.vae = Vae()
        self.vae.load_state_dict({k: torch.from_numpy(w[k]) for k in w.files if k.startswith(("encoder.", "decoder."))}, strict=True)
        self.osc = nn.ParameterDict({k[len("osc_net."):].replace(".", "_"): nn.Parameter(torch.from_numpy(w[k]).reshape(-1) if w[k].ndim == 0 else torch.from_numpy(w[k]))
                                     for k in w.files if k.startswith("osc_net.") and "control_to_state" not in k})
        self.b = nn.Sequential(nn.Linear(4, 32), nn.LeakyReLU(), nn.Linear(32, 32), nn.LeakyReLU(), nn.Linear(32, L))
        self.b.load_state_dict({k[len("osc_net.control_to_state."):]: torch.from_numpy(w[k]) for k in w.files if "control_to_state" in k})

    def matrices(self):
        o = self.osc
        minv = (softplus(o["minv_diag_raw"]) * torch.exp(o["m_scale"])).repeat_interleave(2)
        k = coupling(o["k_raw"], o["k_ground_raw"], o["k_scale"])
        d = coupling(o["d_raw"], o["d_ground_raw"], o["d_scale"])
        return minv, k, d

    def step(self, z, zd, u):
        minv, k, d = self.matrices()
        z0 = self.osc["x0"]
        a = minv * (self.b(u) + z0 @ k.T - z @ k.T)
        zd1 = (zd + DT * a) / (1 + DT * minv * torch.diagonal(d))
        return z + DT * zd1, zd1

    def attention_logits(self, z):
        dec = self.vae.decoder
        b, s = z.shape[0], dec.size
        inp = torch.cat([z.view(b, L, 1, 1).expand(-1, -1, s, s), dec.coords(b, z.device)], 1)
        logits = dec.attention_net(inp)
        return torch.cat([logits, dec.bg * torch.ones(b, 1, s, s)], 1)


def radial(p, v):
    n = p.shape[1]
    i, j = torch.triu_indices(n, n, 1)
    r, rv = p[:, i] - p[:, j], v[:, i] - v[:, j]
    rad = (rv * r).sum(-1) / torch.sqrt((r ** 2).sum(-1) + 1e-8)
    speed = torch.sqrt((v ** 2).sum(-1) + 1e-8)
    return torch.clamp(rad / (0.5 * (speed[:, i] + speed[:, j]) + 1e-6), -1, 1)


def losses(m, x, xd, u, rx, ru, eps):
    enc = m.vae.encoder
    with fwAD.dual_level():
        out = fwAD.unpack_dual(enc(fwAD.make_dual(x, xd)))
        mu, logvar, mu_dot = out.primal[:, :L], out.primal[:, L:], out.tangent[:, :L]
    z0 = m.osc["x0"]
    kl = -0.5 * torch.mean(1 + logvar - (mu - z0.detach()) ** 2 - logvar.exp())
    recon_static = F.mse_loss(m.vae.decoder(mu + torch.exp(0.5 * logvar) * eps), x)
    b = x.shape[0]
    s = b - H
    z, zd = mu[:s], mu_dot[:s]
    dyn, rec = 0.0, 0.0
    for k in range(1, H + 1):
        z, zd = m.step(z, zd, u[k - 1:k - 1 + s])
        dyn = dyn + F.mse_loss(z, mu[k:k + s]) + F.mse_loss(DT * zd, DT * mu_dot[k:k + s])
        rec = rec + F.mse_loss(m.vae.decoder(z), x[k:k + s])
    dyn, rec = dyn / H, rec / H
    mu_r = enc(rx)[:, :L]
    z0b = z0.expand(rx.shape[0], L)
    z1, zd1 = m.step(z0b, torch.zeros_like(z0b), ru)
    steady = (F.mse_loss(mu_r, z0b) + F.mse_loss(z1, z0b) + torch.mean((DT * zd1) ** 2)) / 2
    with fwAD.dual_level():
        lg = fwAD.unpack_dual(m.attention_logits(fwAD.make_dual(mu, mu_dot)))
        w = F.softmax(lg.primal, 1)[:, :-1]
        t = lg.tangent[:, :-1]
        w_dot = w * (t - (w * t).sum(1, keepdim=True))
    speed = torch.sqrt((xd ** 2).sum(1, keepdim=True))
    consistency = torch.mean(w_dot.abs() * (1 - speed / (speed.max() + 1e-8)))
    a = 0.1 * w + 0.9 * w.detach()
    ad = 0.1 * w_dot + 0.9 * w_dot.detach()
    bm, nm, hh, ww = a.shape
    lin = torch.linspace(-1, 1, hh)
    gy, gx = torch.meshgrid(lin, lin, indexing="ij")
    grid = torch.stack([gy.reshape(-1), gx.reshape(-1)], 1)
    sq, dsq = (a ** 2).reshape(bm, nm, -1), (2 * a * ad).reshape(bm, nm, -1)
    tot = sq.sum(-1, keepdim=True) + 1e-8
    com = sq @ grid / tot
    com_dot = (dsq @ grid - com * dsq.sum(-1, keepdim=True)) / tot
    dec = m.vae.decoder
    th = dec.coord_rotation
    rt = torch.stack([torch.stack([torch.cos(th), torch.sin(th)]), torch.stack([-torch.sin(th), torch.cos(th)])])
    q = (mu.view(b, nm, 2) * dec.coord_scale) @ rt + dec.coord_bias.view(1, 1, 2)
    qd = (mu_dot.view(b, nm, 2) * dec.coord_scale) @ rt
    coup = F.mse_loss(radial(q, qd), radial(com, com_dot))
    terms = [recon_static, kl, rec, dyn, steady, consistency, coup]
    total = recon_static + W["beta"] * kl + W["lam_o"] * rec + W["lam_z"] * dyn + W["lam_steady"] * steady \
        + W["lam_attn"] * consistency + W["lam_attn_pos"] * coup
    return total, terms


def main():
    weights, batch = sys.argv[1:3]
    torch.set_num_threads(2)
    w, bt = np.load(weights), np.load(batch)
    m = Von(w)
    t = {k: torch.from_numpy(bt[k]) for k in bt.files}
    res = {"torch": torch.__version__, "threads": torch.get_num_threads()}
    total, terms = losses(m, t["images"], t["images_dot"], t["inputs"], t["rest_images"], t["rest_inputs"], torch.zeros(32, L))
    res["first_losses"] = [float(total)] + [float(v) for v in terms]
    scales = [m.osc[k] for k in ("m_scale", "k_scale", "d_scale")]
    dec = list(m.vae.decoder.parameters())
    ids = {id(p) for p in scales + dec}
    rest = [p for p in m.parameters() if id(p) not in ids]
    opt = torch.optim.AdamW([{"params": dec}, {"params": rest}, {"params": scales, "weight_decay": 0.0}], lr=1e-3, weight_decay=1e-2)
    times = []
    for i in range(7):
        t0 = time.perf_counter()
        total, _ = losses(m, t["images"], t["images_dot"], t["inputs"], t["rest_images"], t["rest_inputs"], torch.randn(32, L))
        opt.zero_grad()
        total.backward()
        torch.nn.utils.clip_grad_norm_(m.parameters(), 1.0)
        opt.step()
        if i >= 2:
            times.append(time.perf_counter() - t0)
    res["step_s"] = float(np.median(times))
    print(json.dumps(res))


if __name__ == "__main__":
    main()
