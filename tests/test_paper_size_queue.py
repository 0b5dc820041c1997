"""configs/paper/paper_size.sh's queue, with a stand-in `squirmsim` on PATH that logs each
sweep it is asked for and sleeps a time set by the scene (no simulation).

The script must ask for every job once: seed 1 of every scene before any scene's later
seeds, in the order given (costliest first), with each scene's later seeds in one sweep;
the lanes must share the jobs, a lane taking the next job when its own ends, so that with
one long first job the other lane runs the rest meanwhile; and the study's wall time must
be recorded (DIR/study.json).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

FAKE = """#!/bin/sh
# squirmsim sweep SCENE --seeds N -o DIR ...: log "start|end lane-pid scene seeds", sleep
scene=$(basename "$2" .toml)
echo "start $$ $scene $4 $(date +%s.%N)" >>"$LOG"
case $scene in long) sleep 1.5 ;; *) sleep 0.2 ;; esac
echo "end $$ $scene $4 $(date +%s.%N)" >>"$LOG"
"""


@pytest.mark.skipif(shutil.which("sh") is None, reason="needs a POSIX sh")
def test_the_lanes_share_one_queue_first_seeds_first(tmp_path):
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    fake = bin_dir / "squirmsim"
    fake.write_text(FAKE)
    fake.chmod(0o755)
    log = tmp_path / "log"
    env = dict(os.environ, PATH=f"{bin_dir}{os.pathsep}{os.environ['PATH']}", LOG=str(log))
    env.update(SCENES="long a b c d", LANES="2", SEEDS="3")
    t0 = time.perf_counter()
    subprocess.run(["sh", str(ROOT / "configs/paper/paper_size.sh"), str(tmp_path / "out")], env=env, check=True)
    wall = time.perf_counter() - t0

    events = [line.split() for line in log.read_text().splitlines()]
    starts = [(e[2], e[3]) for e in events if e[0] == "start"]
    want = [(s, "1") for s in ("long", "a", "b", "c", "d")] + [(s, "3") for s in ("long", "a", "b", "c", "d")]
    assert sorted(starts) == sorted(want), starts  # each job once, later seeds in one sweep
    assert starts[:5] == want[:5], starts  # every first seed is asked for before any later one
    # the second lane ran the four short first seeds while the long one went on
    end_long = next(float(e[4]) for e in events if e[0] == "end" and e[2] == "long" and e[3] == "1")
    short_ends = [float(e[4]) for e in events if e[0] == "end" and e[3] == "1" and e[2] != "long"]
    assert max(short_ends) < end_long, (short_ends, end_long)
    # two lanes: 1.5 + 1.5 s of long jobs and 8 x 0.2 s of short ones end in ~2.3 s, not 4.6 s
    assert wall < 4.0, wall
    rec = json.loads((tmp_path / "out" / "study.json").read_text())
    assert rec["invocations"] and rec["runs"] == 0
