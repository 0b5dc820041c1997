"""Delete-one-block jackknife over independent blocks of tracers.

Every statistic here is a function of sums over blocks (counts, power sums, MSD
sums), so the leave-one-out value is `estimate(total - block_i)`: no data are
re-read. The jackknife handles nonlinear estimators (fits, kurtosis) for which
the plain block standard deviation would be biased.
"""

from __future__ import annotations

import math

import numpy as np


def jackknife(estimate, per_block: np.ndarray, axis: int = 0):
    """Return (estimate on all blocks, jackknife standard error) of `estimate(sums)`.

    `per_block` holds additive per-block quantities along `axis`; `estimate`
    takes their sum over blocks and returns a float or an array.
    """
    per_block = np.moveaxis(np.asarray(per_block), axis, 0)
    total = per_block.sum(axis=0)
    full = np.asarray(estimate(total), dtype=float)
    nb = per_block.shape[0]
    if nb < 2:
        return full, np.full_like(full, math.nan)
    loo = np.array([np.asarray(estimate(total - per_block[i]), dtype=float) for i in range(nb)])
    mean = np.nanmean(loo, axis=0)
    se = np.sqrt((nb - 1) / nb * np.nansum((loo - mean) ** 2, axis=0))
    return full, se
