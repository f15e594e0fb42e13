#!/usr/bin/env python3
"""Plots hand poses dumped by examples/synth_mini.rs (/tmp/fmgpu-synth-hands-*.json): per
row a take's true or synthesised right hand, per column a frame, each finger chain drawn
from the wrist through its joints to its tip, in the wrist's own frame, seen from the back
of the hand (top) and from the thumb's side (bottom half of each cell).

Usage: python3 scripts/plot_hands.py IN.json OUT.png      (needs matplotlib)
"""
import json
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

COLOURS = ["tab:red", "tab:orange", "tab:green", "tab:blue", "tab:purple", "tab:gray"]


def main():
    rows = json.load(open(sys.argv[1]))
    cols = max(len(r["frames"]) for r in rows)
    fig, axes = plt.subplots(2 * len(rows), cols, figsize=(3.0 * cols, 2.6 * len(rows) * 2), squeeze=False)
    for r, row in enumerate(rows):
        for c, (frame, chains) in enumerate(zip(row["frames"], row["poses"])):
            for v, (a, b, view) in enumerate([(0, 2, "back of hand (x, z)"), (0, 1, "side (x, y)")]):
                ax = axes[2 * r + v][c]
                for k, chain in enumerate(chains):
                    ax.plot([p[a] for p in chain], [p[b] for p in chain], "-o", ms=2.5, lw=1.5,
                            color=COLOURS[k % len(COLOURS)])
                ax.plot([0], [0], "ks", ms=4)
                ax.set_aspect("equal")
                ax.tick_params(labelsize=6)
                ax.set_title("%s\nframe %d (%.1f s), %s" % (row["title"], frame, frame / row["fps"], view),
                             fontsize=7)
    fig.tight_layout()
    fig.savefig(sys.argv[2], dpi=90)


if __name__ == "__main__":
    main()
