"""Output files: CSV tables and a summary.json that every subcommand merges into."""

from __future__ import annotations

import csv
import json
import math
import os
from pathlib import Path

import numpy as np

SUMMARY = "summary.json"


def write_csv(path: Path, columns: dict, header_note: str | None = None):
    """Columns of equal length -> CSV with a header row (and an optional '# note' line)."""
    names = list(columns)
    data = [np.asarray(columns[n]).ravel() for n in names]
    n = len(data[0]) if data else 0
    if any(len(d) != n for d in data):
        raise ValueError(f"{path}: columns of unequal length")
    with open(path, "w", newline="", encoding="utf-8") as f:
        if header_note:
            f.write(f"# {header_note}\n")
        w = csv.writer(f)
        w.writerow(names)
        for i in range(n):
            w.writerow([_cell(d[i]) for d in data])


def _cell(v):
    if isinstance(v, (float, np.floating)):
        return "" if not math.isfinite(v) else repr(float(v))
    return v.item() if isinstance(v, np.generic) else v


def to_json(obj):
    """numpy scalars/arrays -> Python; NaN and inf -> None (JSON has neither)."""
    if isinstance(obj, dict):
        return {str(k): to_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_json(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_json(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def merge_summary(out_dir: Path, section: str, content: dict) -> dict:
    """Replace one section of out_dir/summary.json, keeping the others."""
    path = Path(out_dir) / SUMMARY
    summary = {}
    if path.exists():
        try:
            summary = json.loads(path.read_text(encoding="utf-8"))
        except json.JSONDecodeError:
            summary = {}
    summary[section] = to_json(content)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    os.replace(tmp, path)  # atomic: a crash never leaves half a summary
    return summary
