#!/usr/bin/env python3
"""The k-fold table of trained models, from the `evaluate --json` reports.

    python examples/fold_table.py synthetic=/tmp/train/f{fold}-nohue.eval.json \\
        geometric=/tmp/train/f{fold}-geometric.eval.json patch=/tmp/train/f{fold}-patch.eval.json \\
        --folds 0 1 2 3 4 5 6 7

Each argument is NAME=PATTERN, with `{fold}` standing for the fold. Prints
a markdown table: per fold the AUC of PCK@1..100 of each method (and the
median pixel error), then the mean over the folds and, for each method,
the folds on which it beats the first one. A report that is missing is
shown as "–" and left out of the means.
"""
import argparse
import json
import os
import statistics


def load(pattern, fold):
    path = pattern.format(fold=fold)
    if not os.path.exists(path):
        return None
    with open(path) as f:
        o = json.load(f)["overall"]
    return o


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("methods", nargs="+", metavar="NAME=PATTERN")
    ap.add_argument("--folds", type=int, nargs="+", default=list(range(8)))
    a = ap.parse_args()
    methods = [m.split("=", 1) for m in a.methods]
    got = {(name, f): load(pat, f) for name, pat in methods for f in a.folds}
    names = [n for n, _ in methods]
    print("| fold | " + " | ".join(f"{n} AUC (median px)" for n in names) + " |")
    print("|---|" + "---|" * len(names))
    for f in a.folds:
        cells = []
        for n in names:
            o = got[(n, f)]
            cells.append("–" if o is None else f"{o['auc']:.3f} ({o['median_px']:.1f})")
        print(f"| {f} | " + " | ".join(cells) + " |")
    means = []
    for n in names:
        v = [got[(n, f)]["auc"] for f in a.folds if got[(n, f)] is not None]
        means.append(f"**{statistics.mean(v):.3f}** ({len(v)} folds)" if v else "–")
    print("| mean | " + " | ".join(means) + " |")
    first = names[0]
    for n in names[1:]:
        both = [f for f in a.folds if got[(first, f)] is not None and got[(n, f)] is not None]
        wins = [f for f in both if got[(first, f)]["auc"] > got[(n, f)]["auc"]]
        print(f"\n{first} beats {n} on {len(wins)} of {len(both)} folds" + (f" (not on {sorted(set(both) - set(wins))})" if len(wins) < len(both) else ""))


if __name__ == "__main__":
    main()
