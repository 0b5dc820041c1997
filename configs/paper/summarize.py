"""Collect the analyses of a sweep into one markdown table (for docs/reproduction.md).

    python configs/paper/summarize.py runs/reduced/analysis [D0]

Reads every <dir>/<scene>/summary.json written by `squirmsim analyze all`. D0 (default
0.34 um^2/s, the scenes' matched value) sets the active part D_eff - D0 per unit phi_v.
"""

import json
import sys
from pathlib import Path


def lag_entry(entries, lag):
    for e in entries:
        if abs(e["lag"] - lag) < 1e-9:
            return e
    return None


def main():
    root = Path(sys.argv[1])
    D0 = float(sys.argv[2]) if len(sys.argv) > 2 else 0.34
    rows = []
    for f in sorted(root.glob("*/summary.json")):
        d = json.loads(f.read_text())
        if "msd" not in d:
            continue
        phi = d["inputs"].get("phi_v") or 0.0
        m = d["msd"]
        tails = d.get("tails", {}).get("lags", [])
        t12, t30 = lag_entry(tails, 0.12), lag_entry(tails, 0.3)

        def exp(t):
            if not t or not t.get("power_law"):
                return "–"
            p = t["power_law"]
            return f"{p['exponent']:.2f} ± {p['se_jackknife']:.2f}"

        sw = d.get("swimmers", {})
        alpha = (m["d_eff"] - D0) / phi if phi > 0 else float("nan")
        rows.append((f.parent.name, 100 * phi, m["d_eff"], m["d_eff_se"], alpha, m["tau"], exp(t12), exp(t30),
                     sw.get("msd_slope_median_second_half"), sw.get("polar_order_mean"),
                     d.get("kurtosis", {}).get("gaussian_time")))
    print("| scene | φ_v % | D_eff (µm²/s) | (D_eff − D0)/φ_v | τ (s) | tail exponent 0.12 s | 0.3 s "
          "| swimmer MSD slope | polar order | Gaussian after (s) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        sl = "–" if r[8] is None else f"{r[8]:.2f}"
        po = "–" if r[9] is None else f"{r[9]:.2f}"
        gt = "–" if r[10] is None else f"{r[10]:.2f}"
        al = "–" if r[1] == 0 else f"{r[4]:.0f}"
        print(f"| {r[0]} | {r[1]:.2f} | {r[2]:.3f} ± {r[3]:.3f} | {al} | {r[5]:.3f} | {r[6]} | {r[7]} "
              f"| {sl} | {po} | {gt} |")


if __name__ == "__main__":
    main()
