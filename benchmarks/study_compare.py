"""Two paper_size.json reports side by side: D_eff and the kurtosis at 0.12 s per scene,
differences in combined standard errors, and the dilute law's alpha.

    python configs/paper/paper_size_report.py RUNS OUT --no-figures
    python benchmarks/study_compare.py docs/reproduction/paper_size.json OUT/paper_size.json

Each report's scene by the fast method where it has one, else by the full model (as the
report's dilute law takes them). OLD may also be a saved output of this script (.txt): its
"new" columns, to three decimals, stand for a study whose report was not kept.
"""

from __future__ import annotations

import argparse
import json
import math
import re
from pathlib import Path

_ROW = re.compile(r"^(\S+)\s+\S+±\S+\s+(\S+)±(\S+)\s+\S+\s+\S+ /\s+(\S+)\s+\S+ / (\S+)$")
_ALPHA = re.compile(r"new (\S+) ± (\S+)")


def saved(path):
    """(report, scenes) from a saved comparison: the rows' new D_eff, SE, kurtosis and method."""
    out, d = {}, {}
    for line in Path(path).read_text().splitlines():
        m = _ROW.match(line.strip())
        if m:
            k, D, se, kurt, method = m.groups()
            out[k] = {"scene": k, "D_eff": float(D), "D_eff_err": float(se), "kurtosis_0.12": float(kurt)}
            out[k]["method"] = method
        elif line.startswith("alpha:"):
            a, e = _ALPHA.search(line).groups()
            d = {"alpha": float(a), "alpha_err": float(e)}
    return d, out


def entries(path):
    if str(path).endswith(".txt"):
        return saved(path)
    d = json.loads(Path(path).read_text())
    out = {}
    for e in d["scenes"]:
        if e["method"] == "fast" or e["scene"] not in out:
            out[e["scene"]] = e
    return d, out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("old")
    ap.add_argument("new")
    a = ap.parse_args()
    (dold, old), (dnew, new) = entries(a.old), entries(a.new)
    print(f"old: {a.old}\nnew: {a.new}")
    print(f"{'scene':24s} {'old D_eff':>15s} {'new D_eff':>15s} {'z':>6s}  kurtosis 0.12 s old / new  methods")
    for k in sorted(set(old) & set(new), key=lambda s: (new[s]["phi_v"], s)):
        o, n = old[k], new[k]
        z = (n["D_eff"] - o["D_eff"]) / math.hypot(n["D_eff_err"] or 0.0, o["D_eff_err"] or 0.0)
        print(
            f"{k:24s} {o['D_eff']:7.3f}±{o['D_eff_err']:.3f} {n['D_eff']:7.3f}±{n['D_eff_err']:.3f} {z:+6.2f}"
            f"  {o['kurtosis_0.12']:6.2f} / {n['kurtosis_0.12']:6.2f}         {o['method']} / {n['method']}"
        )
    za = (dnew["alpha"] - dold["alpha"]) / math.hypot(dnew["alpha_err"], dold["alpha_err"])
    print(
        f"alpha: old {dold['alpha']:.2f} ± {dold['alpha_err']:.2f}, new {dnew['alpha']:.2f} ± {dnew['alpha_err']:.2f}"
        f" ({za:+.2f} combined SE)"
    )


if __name__ == "__main__":
    main()
