"""Independent checks of files written by `scr record`, with numpy only.

usage:
  check_recording.py layout FILE {smooth|steps}   keys, dtypes, shapes, rest, ranges
  check_recording.py static STEPS.npz STATIC.npz  recompute the static set the authors' way
Exit status 0 on success; an assertion message otherwise.
"""
import sys

import numpy as np


def check_layout(path, kind):
    d = np.load(path)
    keys = set(d.files)
    required = {"images", "p1", "p2", "p3", "p4", "trajectory_time"}
    assert required <= keys, f"missing keys: {required - keys}"
    extras = {"commanded_p1", "commanded_p2", "commanded_p3", "commanded_p4", "backbone_xy", "tip_xy"}
    assert extras <= keys, f"missing extras: {extras - keys}"
    img = d["images"]
    assert img.dtype == np.uint8, img.dtype
    assert img.ndim == 3 and img.shape[1:] == (32, 32), img.shape
    n = img.shape[0]
    for k in ["p1", "p2", "p3", "p4", "trajectory_time"] + [f"commanded_p{i}" for i in range(1, 5)]:
        a = d[k]
        assert a.dtype == np.float64, (k, a.dtype)
        assert a.shape == (n,), (k, a.shape)
        assert np.all(np.isfinite(a)), k
    assert d["backbone_xy"].dtype == np.float32 and d["backbone_xy"].shape[0] == n
    assert d["backbone_xy"].shape[2] == 2
    assert d["tip_xy"].dtype == np.float64 and d["tip_xy"].shape == (n, 2)
    t = d["trajectory_time"]
    rest = int(np.argmax(t > 0))
    assert np.all(t[:rest] == 0) and np.all(np.diff(t[rest:]) > 0)
    if kind == "smooth":
        assert rest >= 250, rest
    else:
        assert rest == 882, rest
    cmd = np.stack([d[f"commanded_p{i}"] for i in range(1, 5)], axis=1)
    assert cmd.min() >= 0 and cmd.max() <= 0.86 + 1e-12
    p = np.stack([d[f"p{i}"] for i in range(1, 5)], axis=1)
    assert -0.02 < p.min() and p.max() < 0.9, (p.min(), p.max())
    # The robot is visible: the brightest pixels are the white tube and the bar.
    assert img.max() > 200 and np.median(img) < 40
    # Base at the top: the top rows are brighter (bar) than the bottom-left corner.
    assert img[:, :3, :].mean() > img[:, -6:, :8].mean()


def check_static(steps_path, static_path):
    d = np.load(steps_path)
    s = np.load(static_path)
    assert set(s.files) == {"images", "p1", "p2", "p3", "p4"}, s.files
    # The authors' procedure (Process_scr_match2_dataset.ipynb), written independently.
    static_indices = np.arange(1782, len(d["p1"]), 900)
    n_window = 50
    idx, means = [], []
    for i in static_indices:
        win = d["images"][i - n_window:i]
        means.append([np.mean(d[k][i - n_window:i]) for k in ["p1", "p2", "p3", "p4"]])
        mean_image = np.mean(win, axis=0)
        mses = ((win - mean_image) ** 2).mean(axis=(1, 2))
        idx.append(i - n_window + int(np.argmin(mses)))
    means = np.array(means)
    assert s["images"].dtype == np.uint8 and s["images"].shape == (len(idx), 32, 32)
    assert np.array_equal(s["images"], d["images"][idx])
    for c, k in enumerate(["p1", "p2", "p3", "p4"]):
        assert np.allclose(s[k], means[:, c], rtol=0, atol=1e-12), k


if __name__ == "__main__":
    mode = sys.argv[1]
    if mode == "layout":
        check_layout(sys.argv[2], sys.argv[3])
    elif mode == "static":
        check_static(sys.argv[2], sys.argv[3])
    else:
        sys.exit(f"unknown mode {mode}")
    print("ok")
