"""Independent checks of files written by `scr record`, with numpy only.

usage:
  check_recording.py layout FILE {smooth|steps}   keys, dtypes, shapes, rest, ranges
  check_recording.py static STEPS.npz STATIC.npz  recompute the static set the authors' way
  check_recording.py rgb FILE OUT                 an RGB steps recording of a 60 Hz model rig;
                                                  OUT: the same arrays saved by numpy, no `dt`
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


def frame_interval(d):
    """The recording's frame interval: its `dt`, else its time base's step."""
    if "dt" in d.files:
        return float(d["dt"])
    t = d["trajectory_time"]
    return float(np.median(np.diff(t[t > 0])))


def check_static(steps_path, static_path):
    d = np.load(steps_path)
    s = np.load(static_path)
    assert set(s.files) == {"images", "p1", "p2", "p3", "p4", "dt"}, s.files
    dt = frame_interval(d)
    assert abs(float(s["dt"]) - dt) < 1e-6 * dt, (float(s["dt"]), dt)
    # The authors' procedure (Process_scr_match2_dataset.ipynb), written independently; its
    # frame counts are 50 Hz frames, the same seconds at another rate.
    frames = lambda n: int(round(n * 0.02 / dt))
    static_indices = np.arange(frames(1782), len(d["p1"]), frames(900))
    n_window = frames(50)
    idx, means = [], []
    for i in static_indices:
        win = d["images"][i - n_window:i]
        means.append([np.mean(d[k][i - n_window:i]) for k in ["p1", "p2", "p3", "p4"]])
        mean_image = np.mean(win, axis=0)
        mses = ((win - mean_image) ** 2).reshape(len(win), -1).mean(axis=1)
        idx.append(i - n_window + int(np.argmin(mses)))
    means = np.array(means)
    shape = d["images"].shape[1:]
    assert s["images"].dtype == np.uint8 and s["images"].shape == (len(idx),) + shape
    assert np.array_equal(s["images"], d["images"][idx])
    for c, k in enumerate(["p1", "p2", "p3", "p4"]):
        assert np.allclose(s[k], means[:, c], rtol=0, atol=1e-12), k


def check_rgb(path, out):
    d = np.load(path)
    keys = set(d.files)
    required = {"images", "p1", "p2", "p3", "p4", "trajectory_time", "dt"} | {f"commanded_p{i}" for i in range(1, 5)}
    assert required <= keys, f"missing keys: {required - keys}"
    img = d["images"]
    assert img.dtype == np.uint8 and img.ndim == 4 and img.shape[1:] == (3, 32, 32), (img.dtype, img.shape)
    n = img.shape[0]
    dt = d["dt"]
    assert dt.dtype == np.float64 and dt.shape == () and abs(float(dt) - 0.01667) < 1e-12, (dt.dtype, dt.shape, dt)
    for k in ["p1", "p2", "p3", "p4", "trajectory_time"] + [f"commanded_p{i}" for i in range(1, 5)]:
        assert d[k].dtype == np.float64 and d[k].shape == (n,), (k, d[k].dtype, d[k].shape)
    t = d["trajectory_time"]
    rest = int(np.argmax(t > 0))
    # 17.64 s of rest as at 50 Hz, then frames 1/60 s apart.
    assert rest == round(882 * 0.02 / float(dt)), rest
    assert np.allclose(np.diff(t[rest:]), float(dt), rtol=0, atol=1e-9)
    # Colour: the decoder draws a white tube on a dark background, the three channels differ.
    assert img.max() > 200 and np.median(img) < 60
    assert np.abs(img[:, 0].astype(int) - img[:, 2].astype(int)).mean() > 0.5
    np.savez(out, **{k: d[k] for k in d.files if k != "dt"})


if __name__ == "__main__":
    mode = sys.argv[1]
    if mode == "layout":
        check_layout(sys.argv[2], sys.argv[3])
    elif mode == "static":
        check_static(sys.argv[2], sys.argv[3])
    elif mode == "rgb":
        check_rgb(sys.argv[2], sys.argv[3])
    else:
        sys.exit(f"unknown mode {mode}")
    print("ok")
