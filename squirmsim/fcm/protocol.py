"""What the Model and the rigidity predictor ask of a mobility engine, written down.

`fcm.engine.FCM` (the full model) and `fcm.fast.FastFCM` (the fast method) implement
`MobilityEngine`; a new engine (e.g. a wall-bounded one) implements it and joins the
engine list of tests/test_engine_contract.py, which checks the contract on each.

Arrays and units (the scene's own: length, time, viscosity η, force = η length²/time):

* N particles; positions Y (N, 3) in the box (wrapped by the engine), any units of length.
* forces F (N, 3); squirming modes G (N, 3, 3) on ∇Δ and H (N, 3) on ∇²Θ;
  rigidity targets K (N, 3, 3) (the strain ∫E(u)Θ each rigid particle must have).
* stresslets S (N, 3, 3), symmetric traceless, zero for non-rigid particles; the
  rigidity CG works on their five coordinates (nr, 5) (engine.to_five / from_five), nr
  the number of rigid particles in index order.
* flows u: whatever `random_flow` draws and `last_flow_into` writes (a grid field for
  both engines); a background flow is added to the particles' flow unchanged.

Linearity: for fixed positions and a fixed S the velocities are linear in (F, G, H, S,
background) — the mobility M is positive definite and symmetric (to rounding for FCM,
to the tolerance for the fast method, whose small particles are evaluated spectrally). The rigidity solve makes
S depend linearly on (F, G, H, K, background) too, up to the CG tolerance: so the
solution of the whole problem is linear in its right-hand side to the CG tolerance
(`cg_tolerance` on the strain residual). The warm start S0 is any guess: it changes
the solution by at most the CG tolerance (and the work), never what converges.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from .engine import COARSE_ACCURACY, Solution


@dataclass(frozen=True)
class EngineOptions:
    """The solver options both engines take (`[solver]` of a scene, as plain values)."""

    tolerance: float = 1e-4  # target relative error of the particle velocities
    threads: int = 1  # FFTW threads (Numba's are the caller's)
    planning: str = "estimate"  # FFTW planning: "estimate" | "measure"
    cg_max_iterations: int = 200
    precision: str = "double"  # grid precision: "double" | "single"
    # the coarse grid's tolerance in units of the CG tolerance (engine.COARSE_ACCURACY; finer
    # where a beat makes the modes change within a step: engine.BEATING_COARSE_ACCURACY)
    coarse_accuracy: float = COARSE_ACCURACY

    def kwargs(self) -> dict:
        return asdict(self)


@runtime_checkable
class MobilityEngine(Protocol):
    N: int  # particles
    box: np.ndarray  # (3,) edges
    grid: tuple  # the (finest) grid's points per axis
    rigid: np.ndarray  # (N,) bool: the rigidity stresslet is solved for these
    self_strain: np.ndarray  # (N,): E = -self_strain S is a rigid sphere's own strain (Jacobi)
    cg_tolerance: float  # relative strain residual at which the rigidity CG stops
    timers: Any  # {stage: seconds}, cumulative (reporting only)
    counts: Any  # {stage: calls}

    @property
    def two_grid(self) -> bool:
        """The rigidity CG has a coarse map (a coarse grid or a dense matrix): the coarse
        methods below (`coarse_rigidity`, `rigid_response`, `force_strain`) apply."""
        ...

    def set_positions(self, Y: np.ndarray) -> None:
        """Place the particles (Y (N, 3)); every later call is at these positions."""
        ...

    def solve(
        self,
        F: np.ndarray | None = None,
        G: np.ndarray | None = None,
        H: np.ndarray | None = None,
        K: np.ndarray | None = None,
        S0: np.ndarray | None = None,
        background: Any | None = None,
    ) -> Solution:
        """The mobility problem: V (N, 3), Omega (N, 3) where rotation is wanted, E, and
        the rigid particles' S meeting K to `cg_tolerance` from the warm start S0 (None:
        zero); Solution.S_refined is the better base for the next warm start. An engine
        with a background grid (FCM) also takes ``background_cut`` (see `BackgroundGrid`)."""
        ...

    def average(self, u: Any, *, needM: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(V (N, 3), M (N, 3, 3)) of the flow u alone: V = ∫uΔ, M_ij = ∫∂_j u_i Θ where needM."""
        ...

    def rigid_strain(self, u: Any) -> np.ndarray:
        """(nr, 5): the Θ-strain of the flow u at the rigid particles."""
        ...

    def coarse_rigidity(
        self,
        F: np.ndarray | None = None,
        G: np.ndarray | None = None,
        H: np.ndarray | None = None,
        K: np.ndarray | None = None,
        S0: np.ndarray | None = None,
        background_strain: np.ndarray | None = None,
    ) -> np.ndarray | None:
        """(N, 3, 3): S of this configuration on the coarse map alone (CG from S0, to a tenth
        of the CG tolerance), with the rigid response to background_strain (nr, 5) in the
        same CG; None without a coarse map or rigid particles."""
        ...

    def rigid_response(self, r: np.ndarray, target: float) -> tuple[np.ndarray, int]:
        """(x (nr, 5), iterations): B x = r on the coarse map, B = -(map S -> E), to
        |r - B x| <= target."""
        ...

    def force_strain(self, F: np.ndarray) -> np.ndarray:
        """(nr, 5): the Θ-strain at the rigid particles of forces F (N, 3) alone, on the
        coarse map's grid (an approximation, ~1 %, for a warm start)."""
        ...

    def random_flow(self, kT: float, dt: float, seed: int) -> Any:
        """The random flow (fluctuating hydrodynamics) of this engine: draw(step) -> a flow
        that `solve` and `average` take as ``background``/``u``."""
        ...

    def rest(self) -> None:
        """A caller skipped the solve (nothing drives the fluid): the last flow is zero."""
        ...

    def last_flow_into(self, out: Any | None = None) -> Any:
        """The total flow of the last solve (a new field, or written into out)."""
        ...

    def wisdom(self) -> tuple:
        """FFTW wisdom of measured plans (saved with a run's checkpoint)."""
        ...

    def memory_bytes(self) -> int: ...


@runtime_checkable
class BackgroundGrid(Protocol):
    """An engine whose rigid particles can see a background flow through its modes on a
    coarser grid (FCM with a coarse rigidity grid): the random flow's cut there saves one
    fine gather a step. The cut is `cut_to_background_grid` of the flow's spectrum."""

    def background_grid(self) -> Any | None:
        """The background grid's engine, or None where it would not be coarser."""
        ...

    def cut_to_background_grid(self, spec: Any) -> Any | None: ...

    def velocities_with_cut(self, u: Any, cut: Any) -> np.ndarray:
        """V (N, 3) of the flow u, the rigid particles' from its cut."""
        ...


def background_grid_of(engine) -> Any | None:
    """The engine's background grid, None where it has none (not a `BackgroundGrid`)."""
    return engine.background_grid() if isinstance(engine, BackgroundGrid) else None
