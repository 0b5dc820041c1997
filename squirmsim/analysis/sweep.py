"""A phi_v sweep: D_eff of the tracers against the swimmers' volume fraction.

Files with the same swimmer volume fraction (count, radius, box of the swimming
species) are taken as seeds of one scene and pooled. The dilute law
D_eff - D0 = alpha phi_v is fitted by weighted least squares (weights 1/se²) on
scenes with phi_v <= phi_max; D0 is fitted with it unless given.

A `squirmsim sweep` folder (its sweep.json) is read by `sweep_dir`: runs with the same
values are seeds of one scene, pooled; the dilute law is fitted within each family of
scenes that differ only in the keys that change phi_v.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .diffusion import DiffusionFit, fit_msd
from .msd import scene_msd
from .read import AnalysisError, TrajectoryFile, swimmer_volume_fraction
from .scene import SeedPool


def group_by_phi(paths, decimals: int = 9) -> list[tuple[float, list[str]]]:
    """[(phi_v, [paths])] sorted by phi_v."""
    groups: dict[float, list[str]] = {}
    for p in paths:
        with TrajectoryFile(p) as t:
            phi = round(swimmer_volume_fraction(t), decimals)
        groups.setdefault(phi, []).append(str(p))
    return sorted(groups.items())


@dataclass
class ScenePoint:
    phi_v: float
    files: list
    fit: DiffusionFit

    def to_dict(self):
        return {"phi_v": self.phi_v, "files": self.files, **self.fit.to_dict()}


@dataclass
class DiluteFit:
    alpha: float
    alpha_se: float
    d0: float
    d0_se: float  # 0 when D0 was given
    d0_fixed: bool
    phi_max: float
    n_scenes: int
    chi2_per_dof: float

    def to_dict(self):
        return asdict(self)


def fit_dilute_law(phi, d_eff, d_se, phi_max: float = 0.022, d0: float | None = None) -> DiluteFit:
    phi, d_eff, d_se = (np.asarray(a, dtype=float) for a in (phi, d_eff, d_se))
    use = (phi <= phi_max * (1 + 1e-9)) & np.isfinite(d_eff)
    need = 1 if d0 is not None else 2
    if use.sum() < need:
        raise AnalysisError(
            f"the dilute fit needs at least {need} scene(s) with phi_v <= {phi_max:g} "
            f"(got {int(use.sum())}); pass --D0 or more scenes"
        )
    x, y = phi[use], d_eff[use]
    se = d_se[use]
    # Without usable errors (a single block per scene), fall back to equal weights.
    w = 1.0 / se**2 if np.all(np.isfinite(se) & (se > 0)) else np.ones_like(y)
    if d0 is not None:
        yy = y - d0
        alpha = float(np.sum(w * x * yy) / np.sum(w * x * x))
        alpha_se, d0_fit, d0_se = math.sqrt(1.0 / np.sum(w * x * x)), float(d0), 0.0
        resid = yy - alpha * x
    else:
        X = np.column_stack([np.ones_like(x), x])
        A = X.T @ (X * w[:, None])
        d0_fit, alpha = np.linalg.solve(A, X.T @ (w * y))
        cov = np.linalg.inv(A)
        d0_se, alpha_se = math.sqrt(cov[0, 0]), math.sqrt(cov[1, 1])
        resid = y - d0_fit - alpha * x
    dof = len(x) - need
    chi2 = float(np.sum(w * resid**2) / dof) if dof > 0 else math.nan
    if not np.all(np.isfinite(se) & (se > 0)):  # equal weights: scale errors by the scatter
        scale = math.sqrt(chi2) if dof > 0 else math.nan
        alpha_se *= scale
        d0_se *= scale if d0 is None else 0.0
    return DiluteFit(
        alpha=float(alpha),
        alpha_se=float(alpha_se),
        d0=float(d0_fit),
        d0_se=float(d0_se),
        d0_fixed=d0 is not None,
        phi_max=phi_max,
        n_scenes=int(use.sum()),
        chi2_per_dof=chi2,
    )


def sweep(
    paths,
    species: str = "tracer",
    max_lag: float | None = None,
    blocks_per_file: int = 8,
    phi_max: float = 0.022,
    d0: float | None = None,
    skip: float = 0.0,
    seed_errors: bool = False,
):
    """([ScenePoint], DiluteFit or None when too few dilute scenes)."""
    points = []
    for phi, files in group_by_phi(paths):
        with SeedPool(files, species, blocks_per_file, skip, seed_errors) as scene:
            points.append(ScenePoint(phi_v=phi, files=files, fit=fit_msd(scene_msd(scene), max_lag)))
    try:
        law = fit_dilute_law(
            [p.phi_v for p in points], [p.fit.d_eff for p in points], [p.fit.d_eff_se for p in points], phi_max, d0
        )
    except AnalysisError:
        law = None
    return points, law


# ---------------------------------------------------------------- a sweep folder

SWEEP_JSON = "sweep.json"


def is_sweep_dir(path) -> bool:
    return Path(path).is_dir() and (Path(path) / SWEEP_JSON).is_file()


def read_sweep_dir(folder) -> tuple[dict, list[dict]]:
    """(sweep.json, its runs with absolute paths)."""
    folder = Path(folder)
    try:
        record = json.loads((folder / SWEEP_JSON).read_text())
        runs = list(record["runs"])
        for r in runs:
            lacking = [k for k in ("values", "seed", "status", "path") if k not in r]
            if lacking:
                raise KeyError(f"run {r.get('name', '?')} lacks {', '.join(lacking)}")
            r["file"] = str(folder / r["path"])
    except FileNotFoundError:
        raise AnalysisError(f"{folder}: no {SWEEP_JSON} (not a `squirmsim sweep` folder)") from None
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise AnalysisError(f"{folder / SWEEP_JSON}: unreadable sweep record ({exc})") from None
    return record, runs


def _freeze(v):
    return json.dumps(v, sort_keys=True)


def group_runs(runs) -> tuple[list[tuple[dict, list[str], list]], list[dict]]:
    """([(values, [files], [seeds])] of the complete runs in order, [runs not complete])."""
    groups: dict[str, tuple[dict, list, list]] = {}
    missing = []
    for r in runs:
        if r["status"] != "done" or not Path(r["file"]).is_file():
            missing.append(r)
            continue
        g = groups.setdefault(_freeze(r["values"]), (r["values"], [], []))
        g[1].append(r["file"])
        g[2].append(r["seed"])
    return list(groups.values()), missing


@dataclass
class GroupPoint:
    values: dict
    phi_v: float
    files: list
    seeds: list
    fit: DiffusionFit

    def to_dict(self):
        return {
            "values": self.values,
            "phi_v": self.phi_v,
            "seeds": self.seeds,
            "files": self.files,
            **self.fit.to_dict(),
        }


def phi_families(points: list[GroupPoint]) -> list[tuple[dict, list[GroupPoint]]]:
    """Scenes that differ only in keys that change phi_v, with the values they share.

    A key changes phi_v when two scenes that differ in it alone have different phi_v."""
    keys = sorted({k for p in points for k in p.values})
    moves = set()
    for a in points:
        for b in points:
            diff = [k for k in keys if _freeze(a.values.get(k)) != _freeze(b.values.get(k))]
            if len(diff) == 1 and abs(a.phi_v - b.phi_v) > 1e-12:
                moves.add(diff[0])
    fams: dict[str, tuple[dict, list]] = {}
    for p in points:
        fixed = {k: p.values.get(k) for k in keys if k not in moves}
        fams.setdefault(_freeze(fixed), (fixed, []))[1].append(p)
    return [f for f in fams.values() if len({round(p.phi_v, 12) for p in f[1]}) > 1]


def sweep_dir(
    folder,
    species: str = "tracer",
    max_lag: float | None = None,
    blocks_per_file: int = 8,
    phi_max: float = 0.022,
    d0: float | None = None,
    skip: float = 0.0,
    seed_errors: bool = False,
):
    """([GroupPoint], [(shared values, DiluteFit or None)], record, [runs not complete])."""
    record, runs = read_sweep_dir(folder)
    groups, missing = group_runs(runs)
    if not groups:
        raise AnalysisError(f"{folder}: no complete run yet (run the same `squirmsim sweep` again)")
    points = []
    for values, files, seeds in groups:
        with SeedPool(files, species, blocks_per_file, skip, seed_errors) as scene:
            points.append(GroupPoint(values, scene.phi_v(), files, seeds, fit_msd(scene_msd(scene), max_lag)))
    fits = []
    for fixed, fam in phi_families(points):
        try:
            law = fit_dilute_law(
                [p.phi_v for p in fam], [p.fit.d_eff for p in fam], [p.fit.d_eff_se for p in fam], phi_max, d0
            )
        except AnalysisError:
            law = None
        fits.append((fixed, fam, law))
    return points, fits, record, missing
