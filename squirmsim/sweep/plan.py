"""The plan of a sweep: ``--vary KEY=V1,V2,...`` values times seeds, one `RunSpec`
(values, seed, file name) a run, and each run's resolved scene."""

from __future__ import annotations

import asyncio
import hashlib
import itertools
import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

# What distributed raises when a wait runs out: asyncio's TimeoutError, the builtin one
# from Python 3.11 on but a class of its own on 3.10
WAIT_TIMEOUT = (TimeoutError, asyncio.TimeoutError)


class SweepError(ValueError):
    """Bad sweep input: one line naming the option or run."""


# keys a sweep sets itself: varying them would break the naming or the thread rule
RESERVED = {
    "time.seed": "use --seeds",
    "output.path": "the sweep names the files",
    "solver.threads": "use --threads (or let the sweep fill each host)",
}


# ------------------------------------------------------------------------ the plan


def split_values(text: str) -> list[str]:
    """Top-level comma-separated values: commas inside [...], {...} or quotes do not split."""
    out, depth, quote, cur = [], 0, None, []
    for ch in text:
        if quote:
            cur.append(ch)
            if ch == quote:
                quote = None
            continue
        if ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            out.append("".join(cur).strip())
            cur = []
            continue
        cur.append(ch)
    out.append("".join(cur).strip())
    return out


def toml_value(text: str):
    """The value an override ``key=text`` sets (as `--set` parses it): TOML, else a string."""
    import tomli

    try:
        return tomli.loads(f"v = {text.strip()}")["v"]
    except tomli.TOMLDecodeError:
        return text.strip()


def parse_vary(item: str) -> tuple[str, list[str]]:
    key, sep, text = item.partition("=")
    key = key.strip()
    if not sep or not key or not all(key.split(".")):
        raise SweepError(f"--vary: expected KEY=V1,V2,..., got {item!r}")
    if key in RESERVED:
        raise SweepError(f"--vary {key}: not a sweep parameter ({RESERVED[key]})")
    values = split_values(text)
    if any(v == "" for v in values):
        raise SweepError(f"--vary {key}: empty value in {text!r}")
    if len(set(values)) != len(values):
        raise SweepError(f"--vary {key}: repeated value in {text!r}")
    return key, values


def _labels(keys: list[str]) -> dict[str, str]:
    """Short, unique file-name labels: the last key component, longer where that is ambiguous."""
    labels = {}
    for k in keys:
        parts = k.split(".")
        n = 1
        while n < len(parts) and sum(1 for o in keys if o.split(".")[-n:] == parts[-n:]) > 1:
            n += 1
        labels[k] = ".".join(parts[-n:])
    return labels


def _clean(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9.+-]+", "_", text.strip().strip("\"'")).strip("_") or "_"


@dataclass
class RunSpec:
    name: str
    values: dict  # key -> parsed value
    raw: dict  # key -> value as written on the command line
    seed: int
    path: str  # absolute trajectory path
    overrides: list = field(default_factory=list)

    @property
    def file(self) -> str:
        return os.path.basename(self.path)


def plan(varies: list[tuple[str, list[str]]], seeds: list[int], out_dir) -> list[RunSpec]:
    """Every combination of values times seeds, in a stable order (first --vary slowest)."""
    keys = [k for k, _ in varies]
    if len(set(keys)) != len(keys):
        raise SweepError("--vary: a key is given twice")
    labels = _labels(keys)
    out_dir = Path(out_dir).resolve()
    specs, names = [], {}
    for combo in itertools.product(*[vals for _, vals in varies]):
        raw = dict(zip(keys, combo))
        for seed in seeds:
            parts = [f"{labels[k]}-{_clean(v)}" for k, v in raw.items()] + [f"seed-{seed}"]
            name = "_".join(parts)
            if name in names and names[name] != (raw, seed):
                digest = hashlib.sha1(json.dumps([raw, seed], sort_keys=True).encode()).hexdigest()[:8]
                name = f"{name}_{digest}"
            names[name] = (raw, seed)
            specs.append(
                RunSpec(
                    name=name,
                    values={k: toml_value(v) for k, v in raw.items()},
                    raw=raw,
                    seed=seed,
                    path=str(out_dir / f"{name}.h5"),
                    overrides=[f"{k}={v}" for k, v in raw.items()],
                )
            )
    return specs


def load_run_scene(scene_path, sets, spec: RunSpec):
    """The resolved scene of one run: the file, the sweep's --set, its values, its seed and path."""
    from ..scene import load_scene

    overrides = list(sets) + spec.overrides + [f"time.seed={spec.seed}", f"output.path={json.dumps(spec.path)}"]
    return load_scene(scene_path, overrides)
