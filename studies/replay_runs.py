"""One continuous command sequence for the on-policy fine-tunes (bench/on_policy_*.sh).

The training recording's first 80 %, then every bridge run's commanded pressures twice in
shuffled order, each followed by 1.5 s at rest, then an unused rest tail so that the
fine-tune's first 80 % holds both. `scr record --kind replay` replays it on the twin as one
recording with no jumps between runs (the images here are placeholders: the replay films).

Usage: python studies/replay_runs.py TRAINING.npz OUT.npz RECORDINGS_DIR...
"""
import glob
import sys

import numpy as np


def main(training, out, dirs):
    rng = np.random.default_rng(7)
    s = np.load(training)
    n0 = int(len(s['p1']) * 0.8)
    cmd = [np.stack([s['commanded_p%d' % i][:n0] for i in range(1, 5)], 1)]
    time = [s['trajectory_time'][:n0]]
    files = sorted(f for d in dirs for f in glob.glob(d + '/*.npz'))
    if not files:
        sys.exit(f'error: no recordings (*.npz) in {", ".join(dirs)}')
    files = files * 2
    rng.shuffle(files)
    t = time[0][-1]
    for f in files:
        d = np.load(f)
        c = np.concatenate([np.stack([d['commanded_p%d' % i] for i in range(1, 5)], 1), np.zeros((75, 4))])
        cmd.append(c)
        time.append(t + 0.02 * np.arange(1, len(c) + 1))
        t = time[-1][-1]
    train = sum(len(c) for c in cmd)
    tail = train // 4 + 10
    cmd.append(np.zeros((tail, 4)))
    time.append(t + 0.02 * np.arange(1, tail + 1))
    C, T = np.concatenate(cmd), np.concatenate(time)
    arrays = {'images': np.zeros((len(C), 32, 32), np.uint8), 'trajectory_time': T}
    for i in range(4):
        arrays['p%d' % (i + 1)] = C[:, i]
        arrays['commanded_p%d' % (i + 1)] = C[:, i]
    np.savez(out, **arrays)
    print(f'{len(files)} runs, {len(C)} frames; training part {train}, of which replayed runs {train - n0}')


if __name__ == '__main__':
    if len(sys.argv) < 4:
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[2], sys.argv[3:])
