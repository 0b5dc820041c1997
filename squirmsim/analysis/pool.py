"""Several trajectory files of one scene (seeds), pooled for one species.

Statistics are accumulated per *block* of tracers: each file's particles are
split into `blocks_per_file` contiguous groups. Particles are independent across
blocks (different tracers or different seeds), so block-to-block spread gives
honest standard errors even though displacements from overlapping time origins
are correlated. ``seed_errors`` makes each file one block: the errors are then the
spread across seeds (independent runs), which also carries what tracers of one run
share (the same swimmers); ``skip`` drops each file's frames before that time (burn-in),
``until`` those after that time (e.g. to compare a run's halves). ``axes`` are the
directions every displacement statistic pools: x, y, z, and in a film x and y only
(`read.diffusion_axes`): across a film the walls bound the displacement, which is not
transport and must not be mixed into the plane's PDFs, kurtosis or diffusivity.
"""

from __future__ import annotations

import numpy as np

from .read import AnalysisError, TrajectoryFile, diffusion_axes, lags_to_frames, swimmer_volume_fraction


class SeedPool:
    def __init__(
        self,
        paths,
        species: str,
        blocks_per_file: int = 8,
        skip: float = 0.0,
        seed_errors: bool = False,
        until: float | None = None,
    ):
        if not paths:
            raise AnalysisError("no trajectory files given")
        self.paths = [str(p) for p in paths]
        if seed_errors and len(self.paths) < 2:
            raise AnalysisError(
                "--errors seeds: standard errors across seeds need at least 2 files "
                f"of the scene (got {len(self.paths)})"
            )
        self.species = species
        self.skip = float(skip)
        self.until = None if until is None else float(until)
        self.seed_errors = bool(seed_errors)
        blocks_per_file = 1 if seed_errors else blocks_per_file
        self.trajs: list[TrajectoryFile] = []
        try:
            for p in self.paths:
                self.trajs.append(TrajectoryFile(p, skip, until))
            self.infos = [t.info(species) for t in self.trajs]
            self.frame_dt = self.trajs[0].frame_interval(species)
            for t in self.trajs[1:]:
                dt = t.frame_interval(species)
                if abs(dt - self.frame_dt) > 1e-6 * self.frame_dt:
                    raise AnalysisError(
                        f"{t.path}: frame interval {dt:g} differs from {self.frame_dt:g} "
                        f"of {self.paths[0]}; pool only files of one scene"
                    )
            box = self.infos[0].box
            for t, info in zip(self.trajs, self.infos):
                if not np.allclose(info.box, box, rtol=1e-9):
                    raise AnalysisError(f"{t.path}: box differs from {self.paths[0]}; pool only files of one scene")
            self.axes = diffusion_axes(self.trajs[0])
            for t in self.trajs[1:]:
                if diffusion_axes(t) != self.axes:
                    raise AnalysisError(
                        f"{t.path}: walls differ from {self.paths[0]} (a film and a periodic box); "
                        "pool only files of one scene"
                    )
            phis = [swimmer_volume_fraction(t) for t in self.trajs]
            for t, phi in zip(self.trajs, phis):
                if abs(phi - phis[0]) > 1e-9:
                    raise AnalysisError(
                        f"{t.path}: swimmer volume fraction {phi:.4g} differs from {phis[0]:.4g} "
                        f"of {self.paths[0]}; pool only files of one scene (use `sweep` for several)"
                    )
        except Exception:
            self.close()
            raise
        self.n_frames = [t.n_frames(species) for t in self.trajs]
        self.units = self.trajs[0].units
        self.dropped = [t.dropped for t in self.trajs]  # off-cadence last frames left out
        self.counts = [info.count for info in self.infos]
        # Global block id of each particle of each file.
        self.block_ids = []
        offset = 0
        for n in self.counts:
            nb = max(1, min(blocks_per_file, n))
            self.block_ids.append(offset + (np.arange(n) * nb) // n)
            offset += nb
        self.n_blocks = offset

    @property
    def info(self):
        return self.infos[0]

    @property
    def min_frames(self) -> int:
        return min(self.n_frames)

    def frame_lags(self, lags) -> np.ndarray:
        return lags_to_frames(lags, self.frame_dt, self.min_frames)

    def phi_v(self) -> float:
        """Volume fraction of the swimming species (0 without swimmers)."""
        return swimmer_volume_fraction(self.trajs[0])

    def close(self):
        for t in self.trajs:
            t.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def add_by_block(sums: np.ndarray, counts: np.ndarray, values: np.ndarray, blocks: np.ndarray) -> None:
    """Add the per-tracer values (K, n, 3) of n tracers into their blocks' sums (n_blocks, K, 3)
    and tracer counts: the accumulation every lag statistic (MSD, VACF) shares."""
    for b in np.unique(blocks):
        sel = blocks == b
        sums[b] += values[:, sel, :].sum(axis=1)
        counts[b] += sel.sum()
