"""The drive updates, each a chain of steps behind one interface
(:class:`~rigctl.iteration.updates.base.DriveUpdate`: the pairs played and a
gain in, a candidate drive and its own predicted error out):

- :mod:`~rigctl.iteration.updates.model_step`: Newton steps on the trailer's
  physical model calibrated from the iterations
  (:mod:`~rigctl.iteration.updates.newton`), judged by the model;
- :mod:`~rigctl.iteration.updates.secant`: the classic step on an FRF that
  a secant (Broyden) update teaches the test level from the drives played;
- :mod:`~rigctl.iteration.updates.anderson`: the describing step from the
  Anderson-mixed last two iterations;
- :mod:`~rigctl.iteration.updates.describing`: the model re-fitted at the test
  level, one complex factor per response and frequency line;
- :mod:`~rigctl.iteration.updates.classic`: ``d + g H^-1 e``, ``H`` fixed.

:class:`rigctl.iteration.update.DriveIterator` takes the chain that
:data:`UPDATE_STEPS` names for the ``iteration.update`` setting.
"""

#: The ``iteration.update`` choices and the steps each tries, in order
#: (after them, ever smaller classic steps). ``newton`` is the default
#: (chosen on the matrix of rig variants, ``docs/notes/iterate-matrix.md``);
#: ``classic`` is the reference the others are measured against, and the
#: last step of every chain.
UPDATE_STEPS: dict[str, tuple[str, ...]] = {
    "classic": ("classic",),
    "anderson": ("anderson", "describing", "classic"),
    "newton": ("model", "secant", "anderson", "describing", "classic"),
}
