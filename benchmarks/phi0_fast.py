"""The phi_v = 0 paper scene by the fast method (solver.fast_width) against the full model.

    squirmsim sweep configs/paper/phi_0.toml --seeds 6 -o RUNS/fast_phi_0 --workers 2 --set 'solver.method="fast"'
    PYTHONPATH=. python benchmarks/phi0_fast.py RUNS [--fcm docs/reproduction/paper_size.json]

Analyses RUNS/fast_phi_0 as configs/paper/paper_size_report.py does (`squirmsim analyze all`
with the seeds' errors, the kurtosis at 0.12 s) and sets D_eff, <Δx²>/(2Δt) at 0.12, 0.3
and 2 s and the kurtosis at 0.12 s beside the full model's phi_0 entry of the
reproduction (its 3 seeds, the same scene on 192³; the fast method's seeds are cheap: 6
here) and beside kT μ_s, the tracers' periodic self-diffusivity: differences in combined
standard errors. The full model's runs are not kept; their numbers are the report's.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "configs" / "paper"))
import paper_size_report as rep  # noqa: E402


def self_diffusivity(scene_path="configs/paper/phi_0.toml"):
    """kT μ_s of the scene's tracers: their periodic self-mobility (Model.diffusivity, model.md §2)."""
    from squirmsim.model import Model
    from squirmsim.scene import load_scene

    sc = load_scene(scene_path, ['solver.method="fast"'])
    return Model(sc, threads=1).diffusivity(next(s.radius for s in sc.species if s.name == "tracer"))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("runs", type=Path)
    ap.add_argument("--fcm", type=Path, default=Path("docs/reproduction/paper_size.json"))
    a = ap.parse_args()
    fcm = next(e for e in json.loads(a.fcm.read_text())["scenes"] if e["scene"] == "phi_0" and e["method"] == "fcm")
    sc = next(s for s in rep.discover(a.runs) if s.key == "fast_phi_0")
    rep.analyze_scene(sc, a.runs / "analysis", figures=False)
    fast = rep.scene_entry(sc)
    d_self = self_diffusivity()
    rows = [("D_eff (fit)", "D_eff", "D_eff_err")]
    for lag in rep.MSD_LAGS:
        rows.append((f"<dx^2>/(2 dt) at {lag:g} s", f"msd_over_2dt:{lag:g}", None))
    rows.append(("kurtosis at 0.12 s", "kurtosis_0.12", "kurtosis_0.12_err"))

    def get(e, key, err):
        if key.startswith("msd_over_2dt:"):
            v = e["msd_over_2dt"][key.split(":")[1]]
            return v["value"], v["err"]
        return e[key], e[err]

    print(f"kT mu_s of the tracers: {d_self:.5f}")
    print(
        f"phi_0, 4 s: fcm ({fcm['seeds']} seeds, 192^3, {a.fcm}) against fast "
        f"({fast['seeds']} seeds {fast['seed_ids']}, 72^3, {a.runs / 'fast_phi_0'})"
    )
    print(f"{'quantity':28s} {'fcm':>18s} {'fast':>18s} {'fast-fcm (SE)':>14s} {'fast vs kT mu_s (SE)':>21s}")
    for name, key, err in rows:
        (vf, ef), (vs, es) = get(fcm, key, err), get(fast, key, err)
        d = (vs - vf) / math.hypot(ef, es)
        ref = "" if key.startswith("kurtosis") else f"{(vs - d_self) / es:+.2f}"
        print(f"{name:28s} {vf:10.4f} ± {ef:.4f} {vs:10.4f} ± {es:.4f} {d:+14.2f} {ref:>21s}")


if __name__ == "__main__":
    main()
