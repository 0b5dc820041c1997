"""A study's wall time, for configs/paper/paper_size.sh: DIR/study.json.

    python configs/paper/study_time.py DIR STARTED FINISHED     (Unix seconds)

Appends the invocation to DIR/study.json and sums them (a study resumed after a stop is
the sum of its invocations): wall_s, the runs done over every DIR/*/sweep.json, the sum
of their own wall times (runs_wall_s: twice wall_s where two ran side by side all along),
and the commit of the working tree the study ran from.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path


def main(argv=None) -> int:
    out, t0, t1 = argv or sys.argv[1:]
    out, t0, t1 = Path(out), int(t0), int(t1)
    path = out / "study.json"
    rec = json.loads(path.read_text()) if path.is_file() else {"invocations": []}
    rec["invocations"].append({"started": t0, "finished": t1, "wall_s": t1 - t0})
    rec["wall_s"] = sum(i["wall_s"] for i in rec["invocations"])
    runs = [r for p in sorted(out.glob("*/sweep.json")) for r in json.loads(p.read_text())["runs"]]
    rec["runs"] = sum(r["status"] == "done" for r in runs)
    rec["runs_wall_s"] = round(sum(float(r.get("wall_s") or 0.0) for r in runs), 1)
    try:
        git = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True)
        rec["commit"] = git.stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        rec["commit"] = None
    path.write_text(json.dumps(rec, indent=1) + "\n")
    print(f"paper_size: {rec['runs']} runs done, {rec['wall_s']} s of wall time -> {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
