"""The velocity one drifter-corrector step hands to the next.

The paper's drifter moves each particle to the midpoint by the random flow and its
swimming only, so a tracer advected by a squirmer's flow is evaluated half a step behind
where it is: the step is first order in the deterministic flow (0.48 % of a tracer's
displacement at dt = 2e-3 next to a steady squirmer, 1.5 % next to a beating one;
benchmarks/results/gait_dt.txt). Adding the hydrodynamic velocity of the step just taken
(everything that moved the particle but this step's noise and its own swimming) puts the
drifter at the midpoint to O(dt²), for no solve.

That velocity is valid only for a step that starts where the one that made it ended:
an entry is used when the step index follows it and the positions are the ones it left,
bit for bit. Anything else (the first step, `Simulation.set_state`, a test stepping from
fixed positions) gets none, and the step is the paper's. Two entries are kept, so that an
evaluation that is not committed (a run's last frame) leaves its predecessor in place;
both go into checkpoints (`state`/`restore`), so a resumed run continues bitwise.
"""

from __future__ import annotations

import numpy as np


class CarriedVelocity:
    """The last two steps' carried velocities, keyed by step, with the positions each left."""

    def __init__(self) -> None:
        self._entries: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # step -> (Y it left, velocity)

    def get(self, step: int, Y: np.ndarray) -> np.ndarray | None:
        """The velocity left by step - 1, if that step ended exactly at Y."""
        e = self._entries.get(int(step) - 1)
        if e is None or e[0].shape != Y.shape or not np.array_equal(e[0], Y):
            return None
        return e[1]

    def put(self, step: int, Y_end: np.ndarray, V: np.ndarray) -> None:
        step = int(step)
        self._entries[step] = (np.array(Y_end, float), np.array(V, float))
        for k in [k for k in self._entries if k < step - 1 or k > step]:
            del self._entries[k]

    def clear(self) -> None:
        self._entries.clear()

    def state(self) -> dict[str, np.ndarray]:
        """Arrays for a checkpoint (names carry the step: carried_<step>_Y, carried_<step>_V)."""
        out = {}
        for k, (Y, V) in self._entries.items():
            out[f"carried_{k}_Y"] = Y
            out[f"carried_{k}_V"] = V
        return out

    def restore(self, state: dict) -> None:
        self.clear()
        for key, Y in state.items():
            if key.startswith("carried_") and key.endswith("_Y"):
                k = int(key[len("carried_") : -len("_Y")])
                self._entries[k] = (np.array(Y, float), np.array(state[f"carried_{k}_V"], float))
