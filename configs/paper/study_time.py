"""A study's wall time, for configs/paper/paper_size.sh: DIR/study.json.

    python configs/paper/study_time.py DIR STARTED FINISHED     (Unix seconds; paper_size.sh's last step)
    python configs/paper/study_time.py DIR --summary OUT.json   (study.json plus each scene's runs)

The first form appends the invocation to DIR/study.json and sums them (a study resumed
after a stop is the sum of its invocations): wall_s, the runs done over every
DIR/*/sweep.json, the sum of their own wall times (runs_wall_s: about twice wall_s where
two ran side by side all along), and the commit of the working tree the study ran from.
The second writes that record with each sweep's runs and their wall times added
(benchmarks/results/paper_study.json).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path


def _runs(out: Path) -> dict:
    """{sweep folder: [run entries of its sweep.json]}."""
    return {p.parent.name: json.loads(p.read_text())["runs"] for p in sorted(out.glob("*/sweep.json"))}


def record(out: Path, t0: int, t1: int) -> dict:
    path = out / "study.json"
    rec = json.loads(path.read_text()) if path.is_file() else {"invocations": []}
    rec["invocations"].append({"started": t0, "finished": t1, "wall_s": t1 - t0})
    rec["wall_s"] = sum(i["wall_s"] for i in rec["invocations"])
    runs = [r for rs in _runs(out).values() for r in rs]
    rec["runs"] = sum(r["status"] == "done" for r in runs)
    rec["runs_wall_s"] = round(sum(float(r.get("wall_s") or 0.0) for r in runs), 1)
    try:
        git = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True)
        rec["commit"] = git.stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        rec["commit"] = None
    path.write_text(json.dumps(rec, indent=1) + "\n")
    print(f"paper_size: {rec['runs']} runs done, {rec['wall_s']} s of wall time -> {path}")
    return rec


def summary(out: Path, dest: Path) -> dict:
    rec = json.loads((out / "study.json").read_text())
    rec["sweeps"] = {
        name: [{"run": r["name"], "status": r["status"], "wall_s": round(float(r.get("wall_s") or 0.0), 1)} for r in rs]
        for name, rs in _runs(out).items()
    }
    dest.write_text(json.dumps(rec, indent=1) + "\n")
    print(f"study_time: {rec['runs']} runs, {rec['wall_s']} s -> {dest}")
    return rec


def main(argv=None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) == 3 and args[1] == "--summary":
        summary(Path(args[0]), Path(args[2]))
    else:
        out, t0, t1 = args
        record(Path(out), int(t0), int(t1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
