"""The rigidity CG's warm start: what it remembers of past solves, and how it predicts.

Rigidity stresslets of the last two solves, less their response to the random flow
(drawn afresh each step, so unpredictable; with the coarse predictor its self-term
estimate is what is taken out, otherwise its coarse-grid solve): what is left follows
the configuration smoothly, and its linear extrapolation (solves are equally spaced in
time for every stepper) is the warm start. The history is checkpointed (`state`,
`restore`), so a resumed run predicts exactly as the uninterrupted one.

With the coarse predictor (default), the warm start is the coarse map's solution of this
configuration plus the extrapolated fine-coarse difference (measured at the paper's
2.2 % scene: warm residual 0.1-0.2 of the CG target instead of 1-3, so no fine
correction; benchmarks/results/paper_steps_after.txt).

Both that difference and the coarse solution carry the random flow's response, fresh each
step: a line through the last two points doubles it (2η₁ - η₀, √5 of its size), which at
10 and 15 % left the warm residual 1.1-1.9 of the target and cost a fine correction every
step. With `history` = n > 2 the line is fitted to the last n points by least squares:
the noise it carries falls to √(1/n + 3(n+1)/(n(n-1))) of its size (0.78 at n = 8,
`line_ahead_noise`), and a curvature's error grows to (n+1)(n+2)/12 of the two-point
line's (7.5 at 8), so a time-dependent gait keeps two points (the C. reinhardtii scene,
measured before its finer coarse grid, engine.BEATING_COARSE_ACCURACY: 1.15 of the target
with two points, 1.30 with four or eight; a throwaway measurement). Per scene:
benchmarks/results/predictor_history.txt.

Without it, or without a coarse
map, the extrapolated S is corrected on the coarse map for what extrapolation misses:
the background's (random flow's) rigid response, and the forces' change beyond linear
(the barrier's), so that a contact does not cost a fine correction.

Arrays (fcm.protocol): S (N, 3, 3), F (N, 3); works with any `MobilityEngine`.
"""

from __future__ import annotations

import numpy as np

from .engine import PREDICTOR_CG_FACTOR, Solution, from_five
from .protocol import MobilityEngine

# the history a checkpoint keeps (S itself is stored with the positions)
STATE_KEYS = ("S_prev", "F_prev", "F_prev2", "Sc_history", "D_history")
# points of the least-squares line for Brownian scenes with a steady gait (module doc):
# warm residuals over steps 10-39 at 15 %: 1.38 of the target with 2 points, 0.47 with 8;
# at 2.2 % 0.16 and 0.35 (benchmarks/results/predictor_history.txt). Four points, in a
# first throwaway run fitting the difference alone: 0.73 at 15 %, against 0.59 for eight.
NOISY_HISTORY = 8
# the force change's coarse CG stops at this fraction of the CG tolerance
FORCE_CHANGE_CG_FACTOR = 0.1


class RigidityPredictor:
    """The warm start of the rigidity CG for N particles (``rigid`` (N,) bool).

    coarse: predict from the coarse map's solve of each configuration (else extrapolate
    S alone, corrected for the background and the forces' change). history: the points of
    the coarse predictor's lines (2: through the last two; more: least squares, for a
    history the random flow makes noisy; module doc).
    """

    def __init__(self, N: int, rigid: np.ndarray, coarse: bool = True, history: int = 2):
        if int(history) < 2:
            raise ValueError(f"history must be at least 2 points, not {history}")
        self.rigid = np.asarray(rigid, bool)
        self.coarse = bool(coarse)
        self.history = int(history)
        self.S = np.zeros((N, 3, 3))  # the last solve's stresslets, less the background's part
        self.reset()

    def reset(self) -> None:
        """Forget the history (the fluid was at rest: S = 0 there, one point, no extrapolation)."""
        self.S[:] = 0.0
        self.S_prev = None  # None: one point of history, no extrapolation yet
        self.F_prev = self.F_prev2 = None  # forces of the last two solves (for the force change)
        self.Sc_history = []  # coarse-map stresslets (less S_jacobi) of the last solves, oldest first
        self.D_history = []  # their fine-coarse differences, S - Sc

    # --- the predicted solve -----------------------------------------------------------
    def solve(self, engine: MobilityEngine, F, G=None, H=None, K=None, background=None, cut=None) -> Solution:
        """engine.solve warm-started from the history (engine placed at this configuration);
        cut: the background on the engine's background grid (fcm.protocol.BackgroundGrid)."""
        Sc = S_jacobi = None
        if self.coarse:
            Sc, S_jacobi = self._coarse_solution(engine, F, G, H, K, background, cut)
        S0 = self._extrapolated(Sc)
        Sbg, k = None, 0
        if Sc is None:
            S0, Sbg, k = self._corrected(engine, S0, F, background, cut)
        sol = engine.solve(F=F, G=G, H=H, K=K, S0=S0, background=background, **_cut(cut, "background_cut"))
        sol.coarse_iterations += k
        self._remember(F, Sc, S_jacobi, Sbg, sol)
        return sol

    def _coarse_solution(self, engine, F, G, H, K, background, cut):
        """(Sc, S_jacobi): the coarse map's S of this configuration, warm-started from its
        own extrapolation; the background (random flow) joins the same CG (one CG, not
        two), its response kept out of the history by its self-term estimate S_jacobi
        (the self term is ~95 % of it at 2.2 %). (None, None) without a coarse map."""
        Sc_guess = line_ahead(self.Sc_history)
        rb = S_jacobi = None
        if background is not None and self.rigid.any():
            rb = engine.rigid_strain(background, **_cut(cut, "cut"))
            S_jacobi = np.zeros_like(self.S)
            S_jacobi[self.rigid] = from_five(rb / engine.self_strain[self.rigid][:, None])
            Sc_guess = S_jacobi if Sc_guess is None else Sc_guess + S_jacobi
        Sc = engine.coarse_rigidity(F=F, G=G, H=H, K=K, S0=Sc_guess, background_strain=rb)
        return (None, None) if Sc is None else (Sc, S_jacobi)

    def _extrapolated(self, Sc):
        """The warm start from the history: Sc plus the fine-coarse difference carried along
        its line, or S carried linearly through the last two solves (no coarse map)."""
        if Sc is not None:
            D = line_ahead(self.D_history)
            return Sc if D is None else Sc + D
        return self.S if self.S_prev is None else 2.0 * self.S - self.S_prev

    def _force_change(self, F):
        """The forces' departure from their linear extrapolation (None without history)."""
        if self.S_prev is not None and self.F_prev is not None and self.F_prev2 is not None:
            return F - (2.0 * self.F_prev - self.F_prev2)
        if self.F_prev is not None:
            return F - self.F_prev
        return None

    def _corrected(self, engine, S0, F, background, cut):
        """(S0 + the coarse responses to the background and to the force change, the
        background's part Sbg or None, coarse iterations); S0 itself without a coarse map."""
        rigid = self.rigid
        if not rigid.any() or not engine.two_grid:
            return S0, None, 0
        S, Sbg, its = S0, None, 0
        if background is not None:
            rb = engine.rigid_strain(background, **_cut(cut, "cut"))
            xb, k = engine.rigid_response(rb, PREDICTOR_CG_FACTOR * engine.cg_tolerance * float(np.linalg.norm(rb)))
            its += k
            Sbg = np.zeros_like(self.S)
            Sbg[rigid] = from_five(xb)
            S = S + Sbg
        dF = self._force_change(F)
        if dF is not None and np.any(dF != 0):
            rf = engine.force_strain(dF)
            target = FORCE_CHANGE_CG_FACTOR * engine.cg_tolerance * float(np.linalg.norm(rf))
            xf, k = engine.rigid_response(rf, target)
            its += k
            S = np.array(S, float)
            S[rigid] += from_five(xf)
        return S, Sbg, its

    def _remember(self, F, Sc, S_jacobi, Sbg, sol):
        """The history after a solve: S less the background's part (S_jacobi with the
        coarse predictor, Sbg without), from the refined S where the engine gives one."""
        self.F_prev2, self.F_prev = self.F_prev, F
        self.S_prev = self.S
        base = sol.S if sol.S_refined is None else sol.S_refined
        if S_jacobi is not None:
            base = base - S_jacobi  # differences S - Sc (all the warm start uses) unchanged
        self.S = base if Sbg is None else base - Sbg
        if Sc is not None:
            Sc = Sc if S_jacobi is None else Sc - S_jacobi
            self.Sc_history = (self.Sc_history + [Sc])[-self.history :]
            self.D_history = (self.D_history + [self.S - Sc])[-self.history :]

    # --- checkpoint --------------------------------------------------------------------
    def state(self) -> dict:
        """The history beyond S, for a checkpoint (the arrays that are set; the lines'
        points stacked, oldest first)."""
        out = {}
        for k in STATE_KEYS:
            v = getattr(self, k)
            if isinstance(v, list):
                if v:
                    out[k] = np.stack(v)
            elif v is not None:
                out[k] = v
        return out

    def restore(self, state: dict) -> None:
        """The history of `state` (keys missing: not set), S already in place. A checkpoint
        written before the histories (its last two coarse solutions as "Sc", "Sc_prev")
        gives the same two points."""
        for k in ("S_prev", "F_prev", "F_prev2"):
            v = state.get(k)
            setattr(self, k, None if v is None else np.asarray(v, float))
        self.Sc_history = [np.asarray(a, float) for a in state.get("Sc_history", ())][-self.history :]
        self.D_history = [np.asarray(a, float) for a in state.get("D_history", ())][-self.history :]
        if "Sc_history" not in state and "Sc" in state:
            Sc, Sc_prev = np.asarray(state["Sc"], float), state.get("Sc_prev")
            if Sc_prev is not None and self.S_prev is not None:
                self.Sc_history.append(np.asarray(Sc_prev, float))
                self.D_history.append(self.S_prev - self.Sc_history[0])
            self.Sc_history.append(Sc)
            self.D_history.append(self.S - Sc)


def line_ahead(points):
    """The least-squares line through equally spaced points (oldest first), one spacing past
    the last: the last point alone, 2 p₁ - p₀ for two, None for none."""
    n = len(points)
    if n == 0:
        return None
    if n == 1:
        return points[0]
    w = line_ahead_weights(n)
    out = w[0] * points[0]
    for wj, pj in zip(w[1:], points[1:]):
        out = out + wj * pj
    return out


def line_ahead_weights(n: int) -> np.ndarray:
    """Weights of the n points in `line_ahead`: 1/n + t_j t* / Σ t², t centred, t* = (n+1)/2."""
    t = np.arange(n) - 0.5 * (n - 1)
    return 1.0 / n + t * (0.5 * (n + 1)) / float(np.sum(t * t))


def line_ahead_noise(n: int) -> float:
    """The standard deviation `line_ahead` leaves of independent unit noise on the points:
    √(Σ w²) = √(1/n + 3(n+1)/(n(n-1)))."""
    return float(np.sqrt(np.sum(line_ahead_weights(n) ** 2)))


def _cut(cut, name) -> dict:
    """The keyword that passes a background cut, only to the engines that have one."""
    return {} if cut is None else {name: cut}
