"""Published reference values (squirmsim/data/reference.json), with their sources."""

from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path

REFERENCE_FILE = Path(__file__).resolve().parent.parent / "data" / "reference.json"


@lru_cache(maxsize=1)
def load() -> dict:
    with open(REFERENCE_FILE, encoding="utf-8") as f:
        return json.load(f)


def cite(entry: dict) -> str:
    """Full citation of an entry's `source` key."""
    return load()["sources"][entry["source"]]


def leptos_line(phi):
    """D_eff(phi) of Leptos et al. 2009's dilute law."""
    ref = load()["leptos2009_dilute_law"]
    return ref["D0"] + ref["alpha"] * phi


def gaussian_time_for(phi_v: float, rtol: float = 0.1):
    """Thiffeault's Gaussianity time at this phi_v (within rtol), else None."""
    ref = load()["thiffeault2014_gaussian_time"]
    for phi, t in zip(ref["phi_v"], ref["time"]):
        if abs(phi_v - phi) <= rtol * phi:
            return t
    return None
