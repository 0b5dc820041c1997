"""The Python API's `Simulation`: stepping in memory (`squirmsim.simulation`) and the
CLI's run on disk (`squirmsim.run`), joined here so that neither layer imports the other
upwards: `run` builds on `simulation`, and this module on both.
"""

from __future__ import annotations

import os
from collections.abc import Callable

from . import simulation as _simulation
from .run import RunResult, run_simulation


class Simulation(_simulation.Simulation):
    __doc__ = _simulation.Simulation.__doc__

    def run(
        self,
        path: str | os.PathLike | None = None,
        *,
        overwrite: bool = False,
        resume: bool = False,
        progress: Callable[[int, int, dict], None] | None = None,
    ) -> RunResult:
        """Run the scene's `time.steps` from step 0 (or, with ``resume``, from the
        checkpoint of ``path``) writing the H5MD trajectory, fields and checkpoints exactly
        as ``squirmsim run`` does; SIGTERM/SIGINT write a checkpoint and stop
        (``result.interrupted``). ``path`` defaults to the scene's `output.path`.

        Refuses (`SceneError`) an existing file unless ``overwrite`` or ``resume``.
        """
        if self.step_index != 0:
            raise RuntimeError(
                "run() starts from the scene's initial state; this simulation has been "
                "stepped already (make a new Simulation)"
            )
        return run_simulation(self, path=path, overwrite=overwrite, resume=resume, progress=progress)
