"""The drive updates that learn from the iterations, beyond the classic
``d + g H^-1 e`` step of :mod:`rigctl.dsp.update`:

- :mod:`~rigctl.iteration.updates.adaptive`: the FRF model corrected by a
  secant (Broyden) update from the changes between iterations;
- :mod:`~rigctl.iteration.updates.describing`: the model re-fitted at the test
  level, one complex factor per response and frequency line;
- :mod:`~rigctl.iteration.updates.anderson`: the describing step from the
  Anderson-mixed last two iterations;
- :mod:`~rigctl.iteration.updates.newton`: Newton steps on the trailer's
  physical model calibrated from the iterations.

:class:`rigctl.iteration.update.DriveIterator` chooses among them by the
``iteration.update`` setting.
"""
