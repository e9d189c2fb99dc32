#!/usr/bin/env python3
"""Recombines the raw criteria that `outlier_eval synthetic --dump DIR` writes, for weightings
of the max mode and fixed cuts, without classifying again (docs/tools/outliers.md, defaults).

    outlier_eval synthetic --points 30000 --dump DIR > report.md
    python3 tests/bench/outlier_weight_sweep.py DIR report.md \
        --weights 1,1,1,1 1,1,0.9,1 1,1,0.8,1 --cuts 0.8 0.85 0.9

For each weighting: the error 1 - F1 at the best cut per set and skip, and with l = 10 its
ratio to the best peer's error read from the report's targets table; for each cut, the error
of the default-weight (first) weighting at that fixed cut. Needs python3-numpy.
"""
import argparse
import pathlib
import re

import numpy as np


def load(path):
    """(labels, 4 x n criteria) of one dump: count, labels, plane, miniball, reciprocity, stat."""
    raw = path.read_bytes()
    n = int(np.frombuffer(raw[:8], np.uint64)[0])
    labels = np.frombuffer(raw[8:8 + n], np.uint8).astype(bool)
    columns = np.frombuffer(raw[8 + n:8 + n + 16 * n], np.float32).reshape(4, n)
    return labels, columns


def best_cut_error(score, labels):
    """1 - F1 at the best cut 'score >= t' over the distinct scores."""
    order = np.argsort(-score, kind="stable")
    hits = np.cumsum(labels[order])
    removed = np.arange(1, len(order) + 1)
    f1 = 2 * hits / (removed + labels.sum())
    s = score[order]
    last_of_tie = np.r_[s[1:] != s[:-1], True]
    return 1.0 - f1[last_of_tie].max()


def cut_error(score, labels, cut):
    removed = score > cut
    return 1.0 - 2 * (removed & labels).sum() / (removed.sum() + labels.sum())


def combine(columns, weights):
    w = np.asarray(weights, float)
    return (columns * (w / w.max())[:, None]).max(axis=0)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("dump", type=pathlib.Path)
    parser.add_argument("report", type=pathlib.Path)
    parser.add_argument("--weights", nargs="+", default=["1,1,0.9,1", "1,1,1,1"])
    parser.add_argument("--cuts", nargs="*", type=float, default=[])
    args = parser.parse_args()

    peer = {}
    targets = args.report.read_text().split("### Targets", 1)[-1]
    for line in targets.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) > 3 and re.fullmatch(r"[0-9.]+", cells[2]):
            peer[cells[0].split(" (")[0]] = float(cells[2])
    dumps = sorted(args.dump.glob("*.l*.bin"))
    sets = sorted({d.name.split(".l")[0] for d in dumps})
    data = {(s, l): load(args.dump / f"{s}.l{l}.bin") for s in sets for l in (0, 10)}

    print("weights | set: error l=0 / error l=10 (ratio to the best peer)")
    for text in args.weights:
        weights = [float(x) for x in text.split(",")]
        cells = []
        for s in sets:
            e0 = best_cut_error(combine(data[(s, 0)][1], weights), data[(s, 0)][0])
            e10 = best_cut_error(combine(data[(s, 10)][1], weights), data[(s, 10)][0])
            ratio = f" ({e10 / peer[s]:.2f})" if s in peer else ""
            cells.append(f"{s}: {e0:.3f} / {e10:.3f}{ratio}")
        print(text, "|", " | ".join(cells))
    if args.cuts:
        weights = [float(x) for x in args.weights[0].split(",")]
        print(f"fixed cuts, weights {args.weights[0]} | set: error l=0 / error l=10")
        for cut in args.cuts:
            cells = []
            for s in sets:
                e = [cut_error(combine(data[(s, l)][1], weights), data[(s, l)][0], cut)
                     for l in (0, 10)]
                cells.append(f"{s}: {e[0]:.3f} / {e[1]:.3f}")
            print(cut, "|", " | ".join(cells))


if __name__ == "__main__":
    main()
