"""Minimal H5MD trajectory reader for the analysis layer (h5py only).

Follows the layout of docs/architecture.md: per species, wrapped positions in
[0, L), integer images, unwrapped = position + image * box edges. Kept separate
from `squirmsim.io` on purpose, so analysis reads any file of that layout and
depends on nothing but h5py and numpy.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import h5py
import numpy as np


class AnalysisError(ValueError):
    """A problem with the inputs, reported to the user as one line."""


@dataclass(frozen=True)
class SpeciesInfo:
    name: str
    count: int
    radius: float
    swim_speed: float
    beta: float
    box: np.ndarray  # (3,) box edges
    has_orientation: bool

    @property
    def swimming(self) -> bool:
        return self.swim_speed != 0.0

    @property
    def volume(self) -> float:
        return float(np.prod(self.box))


class TrajectoryFile:
    """One H5MD file, opened read-only; use as a context manager.

    ``skip`` (time units) discards a burn-in: frames at times before ``skip`` are not
    seen by any accessor below (times, n_frames and frame indices start after it).
    """

    def __init__(self, path, skip: float = 0.0):
        self.path = os.fspath(path)
        if not (math.isfinite(skip) and skip >= 0):
            raise AnalysisError(f"--skip: expected a time >= 0, got {skip!r}")
        self.skip = float(skip)
        self._first: dict[str, int] = {}
        if not os.path.isfile(self.path):
            raise AnalysisError(f"{self.path}: no such file")
        try:
            self._f = h5py.File(self.path, "r")
        except OSError as exc:
            raise AnalysisError(f"{self.path}: not an HDF5 file ({exc})") from None
        if "particles" not in self._f:
            self._f.close()
            raise AnalysisError(f"{self.path}: no /particles group (not an H5MD trajectory)")
        self._times: dict[str, np.ndarray] = {}
        self._info: dict[str, SpeciesInfo] = {}

    # -- context manager -------------------------------------------------------
    def close(self):
        self._f.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- metadata --------------------------------------------------------------
    @property
    def species(self) -> list[str]:
        return list(self._f["particles"].keys())

    def _group(self, species: str) -> h5py.Group:
        if species not in self._f["particles"]:
            raise AnalysisError(
                f"{self.path}: unknown species {species!r} (has: {', '.join(self.species)})"
            )
        return self._f["particles"][species]

    def info(self, species: str) -> SpeciesInfo:
        if species not in self._info:
            try:
                self._info[species] = self._read_info(species)
            except KeyError as exc:
                raise AnalysisError(f"{self.path}: species {species!r}: missing data ({exc})") from None
        return self._info[species]

    def _read_info(self, species: str) -> SpeciesInfo:
        g = self._group(species)
        attrs = g["species"].attrs if "species" in g else {}
        return SpeciesInfo(
            name=species,
            count=int(g["position/value"].shape[1]),
            radius=float(attrs.get("radius", math.nan)),
            swim_speed=float(attrs.get("swim_speed", 0.0)),
            beta=float(attrs.get("beta", 0.0)),
            box=_box_edges(g["box/edges"]),
            has_orientation="orientation" in g,
        )

    def scene_text(self) -> str:
        try:
            raw = self._f["parameters/scene"][()]
        except KeyError:
            return ""
        return raw.decode() if isinstance(raw, bytes) else str(raw)

    def first_frame(self, species: str) -> int:
        """Index in the file of the first frame kept (the first at time >= skip)."""
        if species not in self._first:
            first = 0
            if self.skip > 0:
                t = np.asarray(self._group(species)["position/time"][()], float)
                n = min(len(t), int(self._group(species)["position/value"].shape[0]))
                t = t[:n]
                tol = 1e-9 * max(self.skip, float(np.median(np.diff(t))) if n > 1 else 1.0)
                first = int(np.searchsorted(t, self.skip - tol, side="left"))
                if first >= n:
                    raise AnalysisError(f"{self.path}: --skip {self.skip:g} leaves no frames of {species!r} "
                                        f"(its last frame is at time {t[-1]:g})" if n else
                                        f"{self.path}: species {species!r} has no frames")
            self._first[species] = first
        return self._first[species]

    def times(self, species: str) -> np.ndarray:
        if species not in self._times:
            t = np.asarray(self._group(species)["position/time"][()], float)
            self._times[species] = t[self.first_frame(species):]
        return self._times[species]

    def n_frames(self, species: str) -> int:
        return int(self._group(species)["position/value"].shape[0]) - self.first_frame(species)

    def _frames(self, species: str, frames):
        """Frame selection after the burn-in -> the same selection in file indices."""
        off = self.first_frame(species)
        if off == 0:
            return frames
        n = self.n_frames(species)
        if isinstance(frames, slice):
            start, stop, step = frames.indices(n)
            if step < 0:
                return np.arange(start, stop, step) + off
            return slice(start + off, stop + off, step)
        if isinstance(frames, (int, np.integer)):
            return int(frames) + (n if frames < 0 else 0) + off
        idx = np.asarray(frames, dtype=np.int64)
        return np.where(idx < 0, idx + n, idx) + off

    def frame_interval(self, species: str) -> float:
        """Time between stored frames; frames must be evenly spaced."""
        t = self.times(species)
        if len(t) < 2:
            raise AnalysisError(f"{self.path}: species {species!r} has fewer than 2 frames")
        d = np.diff(t)
        dt = float(np.median(d))
        if dt <= 0 or np.max(np.abs(d - dt)) > 1e-6 * dt:
            raise AnalysisError(f"{self.path}: frames of {species!r} are not evenly spaced in time")
        return dt

    # -- data ------------------------------------------------------------------
    def wrapped(self, species: str, frames=slice(None), particles=slice(None)) -> np.ndarray:
        frames = self._frames(species, frames)
        return np.asarray(self._group(species)["position/value"][frames, particles], np.float64)

    def unwrapped(self, species: str, frames=slice(None), particles=slice(None)) -> np.ndarray:
        """position + image * L, float64, shape (frames, particles, 3)."""
        frames = self._frames(species, frames)
        g = self._group(species)
        pos = np.asarray(g["position/value"][frames, particles], np.float64)
        if "image" in g:
            img = g["image/value"][frames, particles]
            pos += img.astype(np.float64) * self.info(species).box
        return pos

    def orientation(self, species: str, frames=slice(None), particles=slice(None)) -> np.ndarray:
        g = self._group(species)
        if "orientation" not in g:
            raise AnalysisError(f"{self.path}: species {species!r} has no orientations (not a swimmer)")
        frames = self._frames(species, frames)
        return np.asarray(g["orientation/value"][frames, particles], np.float64)


def swimmer_volume_fraction(traj: TrajectoryFile) -> float:
    """phi_v of all swimming species: sum of N (4/3) pi a^3 over the box volume."""
    total = 0.0
    volume = None
    for name in traj.species:
        info = traj.info(name)
        volume = info.volume
        if info.swimming:
            total += info.count * 4.0 / 3.0 * math.pi * info.radius**3
    return total / volume if volume else 0.0


def default_swimmer_species(traj: TrajectoryFile) -> str:
    """The one swimming species of a file (error if none or several)."""
    names = [s for s in traj.species if traj.info(s).swimming]
    if len(names) != 1:
        what = "no swimming species" if not names else f"several swimming species ({', '.join(names)})"
        raise AnalysisError(f"{traj.path}: {what}; name one with --swimmers")
    return names[0]


def lags_to_frames(lags, frame_dt: float, n_frames: int, rtol: float = 1e-6) -> np.ndarray:
    """Time lags -> integer frame lags; error unless each is a multiple of the frame interval."""
    out = []
    for lag in lags:
        k = lag / frame_dt
        kr = int(round(k))
        if kr < 1 or abs(k - kr) > rtol * max(kr, 1):
            raise AnalysisError(
                f"lag {lag:g} is not a positive multiple of the frame interval {frame_dt:g}"
            )
        if kr >= n_frames:
            raise AnalysisError(
                f"lag {lag:g} ({kr} frames) is not shorter than the trajectory ({n_frames} frames)"
            )
        out.append(kr)
    return np.asarray(out, dtype=np.int64)


def _box_edges(e) -> np.ndarray:
    """H5MD allows fixed edges (a dataset) or time-dependent ones (a step/time/value group);
    squirmsim writes the latter (MDAnalysis needs it), the box never changes."""
    if isinstance(e, h5py.Group):
        return np.asarray(e["value"][0], dtype=np.float64).reshape(3)
    return np.asarray(e[()], dtype=np.float64).reshape(3)
