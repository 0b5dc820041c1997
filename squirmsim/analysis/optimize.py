"""Small numerical tools in plain numpy (the package does not depend on scipy)."""

from __future__ import annotations

import math

import numpy as np


def nelder_mead(f, x0, step=0.1, xtol=1e-8, ftol=1e-10, max_iter=5000):
    """Minimise f over R^n with the Nelder–Mead simplex; returns (x, f(x)).

    Restarted once from the optimum: a collapsed simplex can stall short of it.
    """
    x = np.asarray(x0, dtype=float)
    for _ in range(2):
        x, fx = _nelder_mead_once(f, x, step, xtol, ftol, max_iter)
    return x, fx


def _nelder_mead_once(f, x0, step, xtol, ftol, max_iter):
    n = len(x0)
    simplex = np.vstack([x0] + [x0 + step * np.eye(n)[i] for i in range(n)])
    values = np.array([f(p) for p in simplex])
    for _ in range(max_iter):
        order = np.argsort(values)
        simplex, values = simplex[order], values[order]
        if np.max(np.abs(simplex[1:] - simplex[0])) < xtol and abs(values[-1] - values[0]) <= ftol * (
            abs(values[0]) + ftol
        ):
            break
        centroid = simplex[:-1].mean(axis=0)
        reflected = centroid + (centroid - simplex[-1])
        fr = f(reflected)
        if fr < values[0]:
            expanded = centroid + 2.0 * (centroid - simplex[-1])
            fe = f(expanded)
            simplex[-1], values[-1] = (expanded, fe) if fe < fr else (reflected, fr)
        elif fr < values[-2]:
            simplex[-1], values[-1] = reflected, fr
        else:
            outside = fr < values[-1]
            contracted = centroid + 0.5 * ((reflected if outside else simplex[-1]) - centroid)
            fc = f(contracted)
            if fc < (fr if outside else values[-1]):
                simplex[-1], values[-1] = contracted, fc
            else:  # shrink towards the best point
                simplex[1:] = simplex[0] + 0.5 * (simplex[1:] - simplex[0])
                values[1:] = [f(p) for p in simplex[1:]]
    best = int(np.argmin(values))
    return simplex[best], float(values[best])


def hessian(f, x, rel_step=1e-4):
    """Central-difference Hessian of a scalar f at x."""
    x = np.asarray(x, dtype=float)
    n = len(x)
    h = rel_step * np.maximum(np.abs(x), 1.0)
    H = np.empty((n, n))
    f0 = f(x)
    for i in range(n):
        ei = np.zeros(n)
        ei[i] = h[i]
        H[i, i] = (f(x + ei) - 2 * f0 + f(x - ei)) / h[i] ** 2
        for j in range(i + 1, n):
            ej = np.zeros(n)
            ej[j] = h[j]
            H[i, j] = H[j, i] = (f(x + ei + ej) - f(x + ei - ej) - f(x - ei + ej) + f(x - ei - ej)) / (4 * h[i] * h[j])
    return H


def weighted_linear_fit(x, y, w):
    """y = a + b x by weighted least squares (w = 1/variance): ((a, b), covariance)."""
    X = np.column_stack([np.ones_like(x), x])
    A = X.T @ (X * w[:, None])
    coef = np.linalg.solve(A, X.T @ (w * y))
    return coef, np.linalg.inv(A)


def golden_min(f, lo, hi, tol=1e-10, max_iter=200):
    """Minimise a unimodal f on [lo, hi] by golden-section search; returns x."""
    g = (math.sqrt(5) - 1) / 2
    a, b = lo, hi
    c, d = b - g * (b - a), a + g * (b - a)
    fc, fd = f(c), f(d)
    for _ in range(max_iter):
        if abs(b - a) < tol * (1 + abs(a) + abs(b)):
            break
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - g * (b - a)
            fc = f(c)
        else:
            a, c, fc = c, d, fd
            d = a + g * (b - a)
            fd = f(d)
    return 0.5 * (a + b)
