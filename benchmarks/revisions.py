"""Helpers of the A/B replays (pair_search.py, barrier_search.py): a module of another git
revision importable beside this tree's, and the arguments of a step's last call to a
function, captured from a short run of a scene."""

from __future__ import annotations

import importlib.util
import subprocess
import tempfile
from pathlib import Path

from squirmsim.scene import load_scene
from squirmsim.simulation import Simulation


def _absolute(line: str, package: str) -> str:
    """A relative import of the package's own modules made absolute ("from .x" and "from . import x")."""
    if line.startswith("from . "):
        return f"from {package} {line[len('from . ') :]}"
    if line.startswith("from .") and not line.startswith("from .."):
        return f"from {package}.{line[len('from .') :]}"
    return line


def module_at(rev: str, path: str):
    """The module at `path` (e.g. squirmsim/fcm/fast_pairs.py) of git revision rev, its
    relative imports made absolute (so it runs against this tree's package)."""
    text = subprocess.run(["git", "show", f"{rev}:{path}"], capture_output=True, text=True, check=True).stdout
    package = path.rsplit("/", 1)[0].replace("/", ".")
    text = "\n".join(_absolute(line, package) for line in text.splitlines())
    name = Path(path).stem + "_rev"
    file = Path(tempfile.mkdtemp()) / f"{name}.py"
    file.write_text(text + "\n")
    spec = importlib.util.spec_from_file_location(name, file)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def captured_call(owner, name: str, scene_path: str, sets, steps: int, out: str):
    """The positional arguments of the last call to owner.name (a method's include self)
    while a fast-method Simulation of the scene runs `steps` steps on 2 threads."""
    seen = {}
    real = getattr(owner, name)

    def spy(*a, **k):
        seen["args"] = a
        return real(*a, **k)

    setattr(owner, name, spy)
    try:
        sc = load_scene(scene_path, [f"output.path={out}", 'solver.method="fast"', *sets])
        Simulation(sc, threads=2).step(steps)
    finally:
        setattr(owner, name, real)
    return seen["args"]
