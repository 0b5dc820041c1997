"""Plain typed objects a scene file resolves to (no physics, no I/O).

`squirmsim.scene` fills these from TOML; every other layer reads them.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

from .units import Units


class SceneError(ValueError):
    """A scene problem, reported to the user as one line: ``key: problem``."""

    def __init__(self, key: str, problem: str):
        self.key = key
        self.problem = problem
        super().__init__(f"{key}: {problem}" if key else problem)


@dataclass(frozen=True)
class FourierSeries:
    """f(t) = mean + sum_k sin[k] sin((k+1) w t) + cos[k] cos((k+1) w t)."""

    mean: float
    sin: tuple[float, ...] = ()
    cos: tuple[float, ...] = ()


@dataclass(frozen=True)
class Gait:
    """Beat of a squirmer. kind 'steady' has period 0 and empty series.

    The series are *shapes*; the engine scales both by one factor so that the beat
    mean of U equals the species' swim_speed, then B2 by beta over the shapes' own beta
    (0.12 for "chlamydomonas", the paper's tuned gait; mean(B2)/mean(B1) for a table).
    """

    kind: str = "steady"  # "steady" | "chlamydomonas" | "fourier"
    period: float = 0.0
    U: FourierSeries | None = None
    B2: FourierSeries | None = None


@dataclass
class Species:
    name: str
    radius: float
    count: int
    # (count, 3) in [0, L); after parsing always set, random ones drawn from the seed.
    positions: np.ndarray | None = None
    positions_source: str = "random"  # "random" (regenerated from the seed) | "inline" | the file path
    force: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rigid: bool = True
    swim_speed: float = 0.0
    beta: float = 0.0
    # (count, 3) unit vectors for swimming species after parsing; None for passive ones.
    orientations: np.ndarray | None = None
    orientations_source: str = "random"  # "random" | "inline" | the file path | "none" (passive)
    flow: bool = True
    gait: Gait = field(default_factory=Gait)
    phase: str = "synchronous"  # "synchronous" | "random" | "half-shifted"
    # (count,) beat phase offsets in radians for swimming species (None otherwise):
    # particle k beats at w t + phases[k]. Filled by the scene from `phase` and the seed.
    phases: np.ndarray | None = None

    def __eq__(self, other):
        # Array-aware field comparison (the generated __eq__ would compare arrays
        # elementwise). The *_source fields are provenance, not content: a scene whose
        # file positions were inlined is the same scene.
        if not isinstance(other, Species):
            return NotImplemented
        for f in fields(self):
            if f.name in ("positions_source", "orientations_source"):
                continue
            a, b = getattr(self, f.name), getattr(other, f.name)
            if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
                if a is None or b is None or not np.array_equal(a, b):
                    return False
            elif a != b:
                return False
        return True

    @property
    def swims(self) -> bool:
        return self.swim_speed > 0.0

    @property
    def squirms(self) -> bool:
        """Generates squirming flow (modes H, G): swims and flow = true."""
        return self.swims and self.flow


@dataclass
class Domain:
    box: tuple[float, float, float]
    grid: tuple[int, int, int] | None  # None = "auto"
    walls: str = "periodic"  # "stress-free": free-slip planes z = 0 and z = Lz (a film)

    @property
    def film(self) -> bool:
        return self.walls == "stress-free"


@dataclass
class Thermal:
    kT: float = 0.0
    match_species: str | None = None  # when kT came from match_diffusivity
    match_D0: float | None = None


@dataclass
class Steric:
    enabled: bool = True
    strength: float | None = None  # F_ref; None = automatic (see physics.steric)
    range: float = 1.1  # R_ref / (a_i + a_j)
    overlap_stop: float = 0.7  # stop when r < overlap_stop (a_i + a_j)
    scaling: str = "largest"  # s_ij = min(a_i, a_j) / a_largest, or / max(a_i, a_j) per pair ("pair")


@dataclass
class Time:
    dt: float
    steps: int
    seed: int = 0
    integrator: str = "auto"  # auto | euler | midpoint | euler-maruyama | drifter-corrector | drifter-corrector-paper


@dataclass
class Output:
    path: str
    every: int = 10
    fields_every: int = 0  # 0: no velocity-field snapshots
    fields_stride: int = 1  # store every n-th grid point per direction
    checkpoint_every: int = 1000


@dataclass
class Solver:
    tolerance: float = 1e-4
    threads: int = 0  # 0 = all cores
    cg_max_iterations: int = 200
    fft_planning: str = "estimate"  # "estimate" is bit-reproducible across thread counts
    two_grid: str = "auto"  # rigidity CG on a coarse grid when the rigid particles are large
    precision: str = "double"  # "single": float32 grids (velocity error ~1e-6, fcm/stokes.py)
    method: str = "fcm"  # "fast": one grid set by the large particles, small ones coupled spectrally
    fast_width: float | None = None  # the fast method's Σ where no species is large ("auto": None)


@dataclass
class Scene:
    domain: Domain
    viscosity: float
    species: list[Species]
    thermal: Thermal
    steric: Steric
    time: Time
    output: Output
    solver: Solver
    # Provenance, not content: not compared, so parse(to_toml(scene)) == scene.
    source: str = field(default="", compare=False)  # path of the scene file ("" when built in code)
    text: str = field(default="", compare=False)  # the TOML text as read
    units: Units = field(default_factory=Units)  # names for printouts and labels only
    notes: list = field(default_factory=list, compare=False)  # what parsing changed (printed by the CLI)
