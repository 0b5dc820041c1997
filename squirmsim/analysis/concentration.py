"""A phi_v sweep: D_eff of the tracers against the swimmers' volume fraction.

Files with the same swimmer volume fraction (count, radius, box of the swimming
species) are taken as seeds of one scene and pooled. The dilute law
D_eff - D0 = alpha phi_v is fitted by weighted least squares (weights 1/se²) on
scenes with phi_v <= phi_max; D0 is fitted with it unless given. A scene's phi_v comes
from integer swimmer counts (a scene stating volume_fraction = 0.022 holds 64 squirmers,
phi_v = 0.02203), so it is taken as <= phi_max when it is within the half swimmer that
rounding a count from phi_max can add: phi_v <= phi_max (1 + 1 / (2 N_swimmers)).

Every scene's D_eff carries the trust verdict of `analyze msd` (`msd.msd_problems`:
ballistic or not-yet-diffusive fit, drift-dominated MSD, no or a large standard error):
``trusted`` and ``warnings``. The dilute fit leaves untrusted scenes out and lists them
(``phi_untrusted_left_out``): one ballistic point (D_eff of 10^4 where the law gives 1)
would decide alpha alone.

A `squirmsim sweep` folder (its sweep.json) is read by `sweep_dir`: runs with the same
values are seeds of one scene, pooled; the dilute law is fitted within each family of
scenes that differ only in the keys that change phi_v.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .diffusion import DiffusionFit, fit_msd
from .msd import msd_problems, scene_msd
from .pool import SeedPool
from .read import AnalysisError, TrajectoryFile, swimmer_volume_fraction


def n_swimmers(path) -> int:
    """Particles of the swimming species of a file (what phi_v counts)."""
    with TrajectoryFile(path) as t:
        return sum(t.info(s).count for s in t.species if t.info(s).swimming)


def scene_fit(scene: SeedPool, max_lag: float | None = None) -> tuple[DiffusionFit, list[str]]:
    """(the MSD fit of a pooled scene, why its D_eff is not to be trusted): the verdict of
    `analyze msd` on the same files."""
    full = scene_msd(scene)
    fit = fit_msd(full, max_lag)
    if not fit.finite:
        return fit, [
            f"not enough data for the MSD fit ({scene.min_frames} frames; the fit needs lags "
            "up to a quarter of the run, at least 9 frames)"
        ]
    return fit, msd_problems(scene, full, fit)


def _phis(values) -> str:
    return ", ".join(f"{v:.6g}" for v in values)


def group_by_phi(paths, decimals: int = 9) -> list[tuple[float, list[str]]]:
    """[(phi_v, [paths])] sorted by phi_v."""
    groups: dict[float, list[str]] = {}
    for p in paths:
        with TrajectoryFile(p) as t:
            phi = round(swimmer_volume_fraction(t), decimals)
        groups.setdefault(phi, []).append(str(p))
    return sorted(groups.items())


class _Trusted:
    """A point's D_eff with `analyze msd`'s verdict: `problems`, why it is not to be trusted."""

    problems: list

    @property
    def trusted(self) -> bool:
        return not self.problems

    def verdict(self) -> dict:
        return {"trusted": self.trusted, "warnings": list(self.problems)}


@dataclass
class ScenePoint(_Trusted):
    phi_v: float
    files: list
    fit: DiffusionFit
    n_swimmers: int = 0
    problems: list = field(default_factory=list)  # why D_eff is not trusted (empty: trusted)

    def to_dict(self):
        return {
            "phi_v": self.phi_v,
            "n_swimmers": self.n_swimmers,
            "files": self.files,
            **self.fit.to_dict(),
            **self.verdict(),
        }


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
    phi_used: list = field(default_factory=list)
    phi_above_max: list = field(default_factory=list)  # scenes beyond phi_max, left out
    phi_untrusted_left_out: list = field(default_factory=list)  # dilute scenes whose D_eff is not trusted

    def to_dict(self):
        return asdict(self)


def dilute_selection(phi, phi_max: float, n_swimmers=None) -> np.ndarray:
    """Which scenes are within phi_max: phi_v <= phi_max (1 + 1 / (2 N_swimmers)), the half
    swimmer that rounding a count from a volume fraction can add (no tolerance without counts)."""
    phi = np.asarray(phi, dtype=float)
    n = np.zeros(len(phi)) if n_swimmers is None else np.asarray(n_swimmers, dtype=float)
    tol = np.where(n > 0, 0.5 / np.maximum(n, 1.0), 0.0)
    return phi <= phi_max * (1 + tol) * (1 + 1e-9)


def fit_dilute_law(
    phi, d_eff, d_se, phi_max: float = 0.022, d0: float | None = None, *, n_swimmers=None, trusted=None
) -> DiluteFit:
    """The weighted dilute fit over the scenes within phi_max (`dilute_selection`) whose
    D_eff is trusted (``trusted``: one bool per scene, default all)."""
    phi, d_eff, d_se = (np.asarray(a, dtype=float) for a in (phi, d_eff, d_se))
    dilute = dilute_selection(phi, phi_max, n_swimmers)
    ok = np.ones(len(phi), bool) if trusted is None else np.asarray(trusted, dtype=bool)
    use = dilute & ok & np.isfinite(d_eff)
    above, untrusted = phi[~dilute].tolist(), phi[dilute & ~ok].tolist()
    need = 1 if d0 is not None else 2
    if use.sum() < need:
        raise AnalysisError(
            f"the dilute fit needs at least {need} trusted scene(s) with phi_v <= {phi_max:g} "
            f"(got {int(use.sum())}"
            + (f"; above it, left out: phi_v = {_phis(above)}" if above else "")
            + (f"; not trusted, left out: phi_v = {_phis(untrusted)}" if untrusted else "")
            + "); pass --D0, a larger --phi-max or more scenes"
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
        phi_used=x.tolist(),
        phi_above_max=above,
        phi_untrusted_left_out=untrusted,
    )


def _fit_points(points, phi_max, d0) -> DiluteFit:
    return fit_dilute_law(
        [p.phi_v for p in points],
        [p.fit.d_eff for p in points],
        [p.fit.d_eff_se for p in points],
        phi_max,
        d0,
        n_swimmers=[p.n_swimmers for p in points],
        trusted=[p.trusted for p in points],
    )


def dilute_fit_problem(points, phi_max: float = 0.022, d0: float | None = None) -> str | None:
    """Why the points give no dilute fit, in words (None when they give one)."""
    try:
        _fit_points(points, phi_max, d0)
    except AnalysisError as exc:
        return str(exc)
    return None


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
            fit, problems = scene_fit(scene, max_lag)
        points.append(ScenePoint(phi, files, fit, n_swimmers(files[0]), problems))
    try:
        law = _fit_points(points, phi_max, d0)
    except AnalysisError:  # the reason: dilute_fit_problem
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
class GroupPoint(_Trusted):
    values: dict
    phi_v: float
    files: list
    seeds: list
    fit: DiffusionFit
    n_swimmers: int = 0
    problems: list = field(default_factory=list)  # why D_eff is not trusted (empty: trusted)

    def to_dict(self):
        return {
            "values": self.values,
            "phi_v": self.phi_v,
            "n_swimmers": self.n_swimmers,
            "seeds": self.seeds,
            "files": self.files,
            **self.fit.to_dict(),
            **self.verdict(),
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
            fit, problems = scene_fit(scene, max_lag)
            phi = scene.phi_v()
        points.append(GroupPoint(values, phi, files, seeds, fit, n_swimmers(files[0]), problems))
    fits = []
    for fixed, fam in phi_families(points):
        try:
            law = _fit_points(fam, phi_max, d0)
        except AnalysisError:  # the reason: dilute_fit_problem
            law = None
        fits.append((fixed, fam, law))
    return points, fits, record, missing
