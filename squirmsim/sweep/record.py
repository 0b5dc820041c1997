"""``DIR/sweep.json``: every run's values, seed, path, status, wall time and attempts,
rewritten atomically as runs finish."""

from __future__ import annotations

import datetime as _dt
import json
import os
from pathlib import Path

SWEEP_JSON = "sweep.json"
ATTEMPT_KEYS = ("start_step", "step", "steps_done", "wall_s", "threads", "host", "status")


# ------------------------------------------------------------------------ the record


def utc_now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def read_record(out_dir) -> dict:
    p = Path(out_dir) / SWEEP_JSON
    try:
        return json.loads(p.read_text())
    except (OSError, ValueError):
        return {}


def write_record(out_dir, record: dict) -> None:
    """Atomically: a kill leaves the previous sweep.json or the new one, never half of one."""
    p = Path(out_dir) / SWEEP_JSON
    tmp = p.with_name(f"{p.name}.tmp{os.getpid()}")
    tmp.write_text(json.dumps(record, indent=1, default=str) + "\n")
    os.replace(tmp, p)


def summarise(record: dict) -> None:
    runs = record["runs"]
    record["done"] = sum(1 for r in runs if r["status"] == "done")
    record["failed"] = sum(1 for r in runs if r["status"] == "failed")
    record["interrupted"] = sum(1 for r in runs if r["status"] == "interrupted")
