"""A phi_v sweep: D_eff of the tracers against the swimmers' volume fraction.

Files with the same swimmer volume fraction (count, radius, box of the swimming
species) are taken as seeds of one scene and pooled. The dilute law
D_eff - D0 = alpha phi_v is fitted by weighted least squares (weights 1/se²) on
scenes with phi_v <= phi_max; D0 is fitted with it unless given.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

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
    d0_se: float            # 0 when D0 was given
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
    return DiluteFit(alpha=float(alpha), alpha_se=float(alpha_se), d0=float(d0_fit), d0_se=float(d0_se),
                     d0_fixed=d0 is not None, phi_max=phi_max, n_scenes=int(use.sum()), chi2_per_dof=chi2)


def sweep(paths, species: str = "tracer", max_lag: float | None = None, blocks_per_file: int = 8,
          phi_max: float = 0.022, d0: float | None = None):
    """([ScenePoint], DiluteFit or None when too few dilute scenes)."""
    points = []
    for phi, files in group_by_phi(paths):
        with SeedPool(files, species, blocks_per_file) as scene:
            points.append(ScenePoint(phi_v=phi, files=files, fit=fit_msd(scene_msd(scene), max_lag)))
    try:
        law = fit_dilute_law([p.phi_v for p in points], [p.fit.d_eff for p in points],
                             [p.fit.d_eff_se for p in points], phi_max, d0)
    except AnalysisError:
        law = None
    return points, law
