"""Drive-file iteration: the procedures over ``play(drive) -> response``.

- :mod:`rigctl.iteration.identify`: system identification (excitation, play,
  FRF estimate, stored as MCAP);
- :mod:`rigctl.iteration.target`: loading and checking targets;
- :mod:`rigctl.iteration.limits`: drive limits enforced before each play;
- :mod:`rigctl.iteration.update`: the iteration itself, pure numerics, with
  the divergence guard; its updates behind one interface in
  :mod:`rigctl.iteration.updates` (``anderson``, and ``newton``, the default);
- :mod:`rigctl.iteration.liftoff`: tyre lift-off found on the load cells;
- :mod:`rigctl.iteration.session`: the crash-safe session directory;
- :mod:`rigctl.iteration.run`: a whole session on a rig, new or resumed
  (its loop: :mod:`rigctl.iteration.runner`).

The algorithm never touches hardware: it plays drives through
:func:`rigctl.runtime.play.play_drive`, so it runs unchanged on the simulated rig,
the CAN emulator or a real rig.
"""

from rigctl.iteration.identify import (
    Identification,
    IdentifySettings,
    identify_rig,
    load_frf,
    save_identification,
)
from rigctl.iteration.run import SessionResult, resume_session, run_session
from rigctl.iteration.target import IterationTarget, load_target
from rigctl.iteration.update import DriveIterator, IterationSettings, StepResult

__all__ = [
    "DriveIterator",
    "Identification",
    "IdentifySettings",
    "IterationSettings",
    "IterationTarget",
    "SessionResult",
    "StepResult",
    "identify_rig",
    "load_frf",
    "load_target",
    "resume_session",
    "run_session",
    "save_identification",
]
