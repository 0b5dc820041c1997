"""Fig. 10 drawn again from the long runs of the differences study (issue 21): g(r, θ) at
2.2 %, 10 % (3 seeds x 20 s each) and 15 % (the full model's 4 s run), one colour scale up
to the largest g shown, with the front shell's and the aft wake's numbers.

    python configs/paper/gr_report.py runs/differences docs/reproduction

For each scene: `squirmsim analyze gr` (burn-in 0.5 s, the analysis's default bins, errors
across seeds where there are 2 or more) into RUNS/STAGE/gr, then DOCS/differences/fig10_gr.png
and DOCS/differences/gr.json: the front shell (θ < 30°: the largest g and its r) and the
aft wake (θ > 150°: g in the first bin outside the exclusion radius, and the distance
from the squirmer's surface at which g first reaches 0.9).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from compare import read as read_csv  # noqa: E402
from paper_size_report import draw_gr  # noqa: E402

STAGES = (("long_2.2", "φ_v = 2.2 %"), ("long_10", "φ_v = 10 %"), ("fcm_15", "φ_v = 15 % (fcm)"))
SKIP = 0.5
FRONT, AFT = 30.0, 150.0  # degrees from the swimming direction
RECOVERED = 0.9
A_SWIMMER = 5.0


def shell_and_wake(csv) -> dict:
    c = read_csv(csv)
    r, th, g = (np.asarray(c[k], float) for k in ("r", "theta", "g"))
    rc, tc = np.unique(r), np.unique(th)
    G = g.reshape(len(rc), len(tc))
    deg = np.degrees(tc)
    front = G[:, deg < FRONT].mean(axis=1)
    aft = G[:, deg > AFT].mean(axis=1)
    occupied = np.flatnonzero(G.max(axis=1) > 0)
    first = occupied[0] if occupied.size else 0
    i = int(np.argmax(front))
    rec = np.flatnonzero((aft >= RECOVERED) & (np.arange(rc.size) >= first))
    return {
        "front_peak_g": float(front[i]),
        "front_peak_r": float(rc[i]),
        "aft_g_at_contact": float(aft[first]),
        "aft_contact_r": float(rc[first]),
        "aft_recovered_at_r": float(rc[rec[0]]) if rec.size else None,
        "aft_wake_from_surface": float(rc[rec[0]] - A_SWIMMER) if rec.size else None,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", type=Path)
    ap.add_argument("docs", type=Path)
    a = ap.parse_args(argv)
    panels, out = [], {}
    for stage, text in STAGES:
        files = sorted(str(f) for f in (a.runs / stage).glob("*.h5"))
        if not files:
            continue
        folder = a.runs / stage / "gr"
        cmd = ["squirmsim", "analyze", "gr", *files, "-o", str(folder), "--skip", str(SKIP), "--no-figures"]
        if len(files) > 1:
            cmd += ["--errors", "seeds"]
        subprocess.run(cmd, check=True, capture_output=True)
        summary = json.loads((folder / "summary.json").read_text())
        csv = folder / "pair_distribution.csv"
        label = f"{text} ({len(files)} run{'s' if len(files) > 1 else ''})"
        panels.append((label, csv, summary["gr"]["exclusion_radius"]))
        out[stage] = {"runs": len(files), "skip": SKIP, **shell_and_wake(csv)}
        print(stage, out[stage])
    if not panels:
        print(f"gr_report: no runs under {a.runs}", file=sys.stderr)
        return 2
    fig_dir = a.docs / "differences"
    fig_dir.mkdir(parents=True, exist_ok=True)
    draw_gr(panels, fig_dir / "fig10_gr.png", "Fig. 10 (long runs): squirmer–tracer g(r, θ), swimming direction up")
    (fig_dir / "gr.json").write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
