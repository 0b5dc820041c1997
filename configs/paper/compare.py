"""Overlay one statistic from several analysed scenes (the paper's multi-curve figures).

    python configs/paper/compare.py OUT.png LAG DIR [DIR ...]   # displacement PDFs at LAG (s), log scale
    e.g. python configs/paper/compare.py runs/cases_0p12.png 0.12 \
             runs/reduced/analysis/case_i_passive_2.2 runs/reduced/analysis/case_ii_noflow_2.2 \
             runs/reduced/analysis/phi_2.2

Reads pdf_lag_<lag>.csv written by `squirmsim analyze pdf|all`; each curve is labelled by its folder.
"""

import csv
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def read(path):
    with open(path) as f:
        rows = [r for r in csv.reader(line for line in f if not line.startswith("#"))]
    head, body = rows[0], rows[1:]
    cols = {h: [float(r[i]) if r[i] else float("nan") for r in body] for i, h in enumerate(head)}  # empty: no value
    return cols


def main():
    out, lag, dirs = sys.argv[1], float(sys.argv[2]), sys.argv[3:]
    tag = f"{lag:g}".replace(".", "p")
    fig, ax = plt.subplots(figsize=(5.5, 4.2))
    for d in dirs:
        c = read(Path(d) / f"pdf_lag_{tag}.csv")
        x = [xi for xi, y in zip(c["x"], c["density"]) if y > 0]
        y = [y for y in c["density"] if y > 0]
        ax.semilogy(x, y, "-", label=Path(d).name)
    ax.set_xlabel("Δx (µm)")
    ax.set_ylabel(f"P(Δx, Δt = {lag:g} s)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)


if __name__ == "__main__":
    main()
