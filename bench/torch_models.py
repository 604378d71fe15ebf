"""PyTorch baseline for `cargo bench -p scr-cli --bench models`: the VON's encoder and ABCD
decoder written the authors' way (nn.Sequential encoder; ABCD broadcasting every latent's
features to a (batch, maps, H, W, F) tensor), loaded with the very weights of our model, and
timed on the same inputs on this CPU.

usage: torch_models.py WEIGHTS.npz INPUTS.npz OUT.npz   (prints one JSON line of timings)
"""
import json
import sys
import time

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F


class Abcd(nn.Module):
    def __init__(self, latent_dim=10, channels=1, size=32, feature_dim=8, dims_per_map=2, background=1.0):
        super().__init__()
        self.l, self.size, self.f, self.dpa, self.bg = latent_dim, size, feature_dim, dims_per_map, background
        maps = latent_dim // dims_per_map
        self.attention_net = nn.Sequential(
            nn.Conv2d(latent_dim + 2, 128, 1), nn.LeakyReLU(0.2),
            nn.Conv2d(128, 64, 1), nn.LeakyReLU(0.2),
            nn.Conv2d(64, 64, 1), nn.LeakyReLU(0.2),
            nn.Conv2d(64, maps, 1))
        self.background_features = nn.Parameter(torch.zeros(1, feature_dim * dims_per_map, size, size))
        self.latent_expanders = nn.ModuleList([nn.Linear(1, feature_dim) for _ in range(latent_dim)])
        self.decoder = nn.Sequential(
            nn.Conv2d(feature_dim * dims_per_map + 2, 64, 1), nn.LeakyReLU(0.2),
            nn.Conv2d(64, 64, 1), nn.LeakyReLU(0.2),
            nn.Conv2d(64, 64, 1), nn.LeakyReLU(0.2),
            nn.Conv2d(64, channels, 1), nn.Sigmoid())
        if dims_per_map == 2:
            self.coord_scale = nn.Parameter(torch.ones(2))
            self.coord_rotation = nn.Parameter(torch.tensor(0.0))
            self.coord_bias = nn.Parameter(torch.zeros(1, 1, 2))

    def coords(self, b, device):
        lin = torch.linspace(-1, 1, self.size, device=device)
        y, x = torch.meshgrid(lin, lin, indexing="ij")
        return torch.stack([y, x], 0).unsqueeze(0).expand(b, -1, -1, -1)

    def forward(self, z):
        b, s = z.shape[0], self.size
        inp = torch.cat([z.view(b, self.l, 1, 1).expand(-1, -1, s, s), self.coords(b, z.device)], 1)
        logits = self.attention_net(inp)
        logits = torch.cat([logits, self.bg * torch.ones(b, 1, s, s)], 1)
        w = F.softmax(logits, dim=1)
        zu = F.interpolate(z.view(b, self.l, 1, 1), size=(s, s), mode="nearest")
        ex = torch.cat([e(zu[:, i:i + 1].unsqueeze(-1)) for i, e in enumerate(self.latent_expanders)], 1)
        if self.dpa == 2:
            ex = ex.view(b, self.l // 2, 2, s, s, self.f).permute(0, 1, 3, 4, 2, 5).reshape(b, self.l // 2, s, s, 2 * self.f)
        bg = self.background_features.unsqueeze(0).expand(b, -1, -1, -1, -1).permute(0, 1, 3, 4, 2)
        feats = torch.cat([ex, bg], 1)
        att = (w.unsqueeze(-1) * feats).sum(1).permute(0, 3, 1, 2)
        return self.decoder(torch.cat([att, self.coords(b, z.device)], 1))


class Vae(nn.Module):
    def __init__(self):
        super().__init__()
        self.encoder = nn.Sequential(
            nn.Conv2d(1, 32, 4, 2, 1), nn.LeakyReLU(0.2),
            nn.Conv2d(32, 64, 4, 2, 1), nn.LeakyReLU(0.2),
            nn.Conv2d(64, 128, 4, 2, 1), nn.LeakyReLU(0.2),
            nn.Flatten(), nn.Linear(2048, 20))
        self.decoder = Abcd()


def timed(fn, min_seconds=1.0):
    for _ in range(3):
        fn()
    times = []
    start = time.perf_counter()
    while time.perf_counter() - start < min_seconds or len(times) < 10:
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)) * 1e3


def main():
    weights, inputs, out = sys.argv[1:4]
    torch.set_num_threads(2)
    w = np.load(weights)
    vae = Vae()
    state = {k: torch.from_numpy(w[k]) for k in w.files if k.startswith(("encoder.", "decoder."))}
    vae.load_state_dict(state, strict=True)
    vae.eval()
    x = torch.from_numpy(np.load(inputs)["images"])
    z = torch.from_numpy(np.load(inputs)["z"])
    res = {"torch": torch.__version__, "threads": torch.get_num_threads()}
    with torch.no_grad():
        res["decode_b1_ms"] = timed(lambda: vae.decoder(z[:1]))
        res["decode_b32_ms"] = timed(lambda: vae.decoder(z))
        res["encode_b1_ms"] = timed(lambda: vae.encoder(x[:1]))
        res["encode_b32_ms"] = timed(lambda: vae.encoder(x))
        np.savez(out, decoded=vae.decoder(z).numpy(), encoded=vae.encoder(x).numpy())
    print(json.dumps(res))


if __name__ == "__main__":
    main()
