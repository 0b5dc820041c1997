"""The analysis layer's view of a trajectory, over the package's one H5MD reader.

`squirmsim.io.h5md.Trajectory` opens finished files, files a run is still writing and
files of killed runs (SWMR read, committed frames only); this adds what the analyses
need on top: per-species facts (radius, swim speed, orientations), the scene's units,
unwrapped positions by blocks of frames and particles, and evenly spaced frames.

A run whose steps are not a multiple of ``output.every`` ends on an off-cadence frame
(the last step is always written); the analyses use the evenly spaced frames before it
and say so (`TrajectoryFile.dropped`).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

import numpy as np

from ..io import h5md
from ..units import Units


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


def _open(path: str) -> h5md.Trajectory:
    if not os.path.isfile(path):
        raise AnalysisError(f"{path}: no such file")
    try:
        return h5md.open_trajectory(path, recover=True)
    except h5md.NotReadable as exc:  # not HDF5, not a squirmsim trajectory, or damaged: it says which
        raise AnalysisError(str(exc)) from None
    except (OSError, KeyError, ValueError) as exc:
        try:
            marked = h5md.is_open_for_write(path)
        except OSError:
            raise AnalysisError(f"{path}: not an HDF5 file ({exc})") from None
        if marked:
            raise AnalysisError(
                f"{path}: marked open for writing by a run that was opening it or cutting it back "
                f"(or was killed doing so); try again, or `squirmsim resume {path}` if it was killed"
            ) from None
        if isinstance(exc, OSError):
            raise AnalysisError(f"{path}: not an HDF5 file ({exc})") from None
        raise AnalysisError(f"{path}: not a squirmsim H5MD trajectory (missing {exc})") from None


class TrajectoryFile:
    """One H5MD file, opened read-only (also while its run is going); a context manager.

    ``skip`` (time units) discards a burn-in: frames at times before ``skip`` are not
    seen by any accessor below (times, n_frames and frame indices start after it).
    ``until`` (time units, None: the end) likewise drops the frames after it, so that
    e.g. the two halves of a run can be compared.
    """

    def __init__(self, path, skip: float = 0.0, until: float | None = None):
        self.path = os.fspath(path)
        if not (math.isfinite(skip) and skip >= 0):
            raise AnalysisError(f"--skip: expected a time >= 0, got {skip!r}")
        if until is not None and not (math.isfinite(until) and until > skip):
            raise AnalysisError(f"--until: expected a time after --skip ({skip:g}), got {until!r}")
        self.skip = float(skip)
        self.until = None if until is None else float(until)
        self._t = _open(self.path)
        self._f = self._t._f
        self._info: dict[str, SpeciesInfo] = {}
        self._times = None
        self.units = Units.from_scene_text(self._t.scene_toml)
        self.dropped = 0  # off-cadence last frames left out
        self._frames = self._even_frames()
        self._frames = self._last_kept()
        self._first = self._first_kept()

    def _last_kept(self) -> int:
        """Number of frames up to and including the last at time <= until."""
        n = self._frames
        if self.until is None or n == 0:
            return n
        t = np.asarray(self._t.times(), dtype=np.float64)[:n]
        tol = 1e-9 * max(self.until, float(np.median(np.diff(t))) if n > 1 else 1.0)
        last = int(np.searchsorted(t, self.until + tol, side="right"))
        if last == 0:
            self.close()
            raise AnalysisError(f"{self.path}: --until {self.until:g} leaves no frames (the first is at time {t[0]:g})")
        return last

    def _even_frames(self) -> int:
        n = self._t.n_frames()
        t = np.asarray(self._t.times(), dtype=np.float64)
        if n >= 3:
            d = np.diff(t)
            dt = float(np.median(d[:-1]))
            if dt > 0 and abs(d[-1] - dt) > 1e-6 * dt and np.all(np.abs(d[:-1] - dt) <= 1e-6 * dt):
                self.dropped = 1
                return n - 1
        return n

    def _first_kept(self) -> int:
        """Index in the file of the first frame kept (the first at time >= skip)."""
        if self.skip <= 0:
            return 0
        n = self._frames
        t = np.asarray(self._t.times(), dtype=np.float64)[:n]
        tol = 1e-9 * max(self.skip, float(np.median(np.diff(t))) if n > 1 else 1.0)
        first = int(np.searchsorted(t, self.skip - tol, side="left"))
        if first >= n:
            self.close()
            raise AnalysisError(
                f"{self.path}: --skip {self.skip:g} leaves no frames (the last frame"
                f"{' kept by --until' if self.until is not None else ''} is at time {t[-1]:g})"
                if n
                else f"{self.path}: no frames"
            )
        return first

    # -- context manager -------------------------------------------------------
    def close(self):
        self._t.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- metadata --------------------------------------------------------------
    @property
    def species(self) -> list[str]:
        return [s.name for s in self._t.species]

    def _check(self, species: str) -> None:
        if species not in self.species:
            raise AnalysisError(f"{self.path}: unknown species {species!r} (has: {', '.join(self.species)})")

    def info(self, species: str) -> SpeciesInfo:
        self._check(species)
        if species not in self._info:
            s = next(x for x in self._t.species if x.name == species)
            self._info[species] = SpeciesInfo(
                name=species,
                count=s.count,
                radius=float(s.radius if s.radius is not None else math.nan),
                swim_speed=float(s.attrs.get("swim_speed", 0.0)),
                beta=float(s.attrs.get("beta", 0.0)),
                box=np.asarray(self._t.box, dtype=np.float64).reshape(3),
                has_orientation="orientation" in self._f["particles"][species],
            )
        return self._info[species]

    def scene_text(self) -> str:
        return self._t.scene_toml

    def times(self, species: str) -> np.ndarray:
        self._check(species)
        if self._times is None:
            self._times = np.asarray(self._t.times(), dtype=np.float64)[self._first : self._frames]
        return self._times

    def n_frames(self, species: str) -> int:
        self._check(species)
        return self._frames - self._first

    def frame_interval(self, species: str) -> float:
        """Time between stored frames; frames must be evenly spaced."""
        t = self.times(species)
        if len(t) < 2:
            raise AnalysisError(
                f"{self.path}: not enough data: species {species!r} has "
                f"{len(t)} frame{'s' if len(t) != 1 else ''} (at least 2 needed)"
            )
        d = np.diff(t)
        dt = float(np.median(d))
        if dt <= 0 or np.max(np.abs(d - dt)) > 1e-6 * dt:
            raise AnalysisError(f"{self.path}: frames of {species!r} are not evenly spaced in time")
        return dt

    # -- data ------------------------------------------------------------------
    def _frames_slice(self, frames) -> slice:
        """A slice of the frames after the burn-in -> the same frames as file indices."""
        if isinstance(frames, slice):
            start, stop, step = frames.indices(self._frames - self._first)
            if step < 0:
                raise TypeError("frames must be a forward slice")
            return slice(start + self._first, stop + self._first, step)
        raise TypeError("frames must be a slice")

    def _block(self, species, what, frames, particles):
        self._check(species)
        try:
            if isinstance(frames, slice):
                return self._t.block(species, what, self._frames_slice(frames), particles)
            # frame indices (after the burn-in; negative from the end), one slice each
            n = self._frames - self._first
            idx = np.atleast_1d(np.asarray(frames, dtype=np.int64))
            idx = np.where(idx < 0, idx + n, idx)
            if np.any((idx < 0) | (idx >= n)):
                raise IndexError(f"frame index out of range (0..{n - 1})")
            parts = [self._t.block(species, what, slice(self._first + i, self._first + i + 1), particles) for i in idx]
            block = np.concatenate(parts, axis=0)
            return block[0] if np.ndim(frames) == 0 else block
        except (KeyError, OSError) as exc:
            raise AnalysisError(f"{self.path}: species {species!r}: cannot read {what} ({exc})") from None

    def wrapped(self, species: str, frames=slice(None), particles=slice(None)) -> np.ndarray:
        return np.asarray(self._block(species, "position", frames, particles), np.float64)

    def unwrapped(self, species: str, frames=slice(None), particles=slice(None)) -> np.ndarray:
        """position + image * L, float64, shape (frames, particles, 3)."""
        return self._block(species, "unwrapped", frames, particles)

    def orientation(self, species: str, frames=slice(None), particles=slice(None)) -> np.ndarray:
        if not self.info(species).has_orientation:
            raise AnalysisError(f"{self.path}: species {species!r} has no orientations (not a swimmer)")
        return np.asarray(self._block(species, "orientation", frames, particles), np.float64)


def diffusion_axes(traj: TrajectoryFile) -> tuple[int, ...]:
    """The directions a diffusivity pools: x, y, z; in a film (walls = "stress-free") x and
    y only, the film's plane (across it the walls bound the displacement)."""
    try:
        walls = tomllib.loads(traj.scene_text()).get("domain", {}).get("walls", "periodic")
    except (tomllib.TOMLDecodeError, AttributeError):
        walls = "periodic"
    return (0, 1) if walls == "stress-free" else (0, 1, 2)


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


def default_tracer_species(traj: TrajectoryFile) -> tuple[str, str]:
    """(species, why) when --species is not given: the only species, or the only passive
    one; otherwise an error listing the choices."""
    names = traj.species
    if len(names) == 1:
        return names[0], "the only species"
    passive = [s for s in names if not traj.info(s).swimming]
    if len(passive) == 1:
        return passive[0], "the only passive species"
    raise AnalysisError(
        f"{traj.path}: several {'passive ' if passive else ''}species "
        f"({', '.join(passive or names)}); name one with --species"
    )


def lags_to_frames(lags, frame_dt: float, n_frames: int, rtol: float = 1e-6) -> np.ndarray:
    """Time lags -> integer frame lags; error unless each is a multiple of the frame interval."""
    out = []
    for lag in lags:
        k = lag / frame_dt
        kr = round(k)
        if kr < 1 or abs(k - kr) > rtol * max(kr, 1):
            raise AnalysisError(f"lag {lag:g} is not a positive multiple of the frame interval {frame_dt:g}")
        if kr >= n_frames:
            raise AnalysisError(f"lag {lag:g} ({kr} frames) is not shorter than the trajectory ({n_frames} frames)")
        out.append(kr)
    return np.asarray(out, dtype=np.int64)


__all__ = [
    "AnalysisError",
    "SpeciesInfo",
    "TrajectoryFile",
    "default_swimmer_species",
    "default_tracer_species",
    "lags_to_frames",
    "swimmer_volume_fraction",
]
