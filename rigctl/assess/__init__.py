"""Road-friendliness of a run: wheel forces from the load cells
and their measures (:mod:`~rigctl.assess.wheelforce`,
:mod:`~rigctl.assess.measures`), and the bounce test of EU Directive 96/53/EC
Annex II on the rig (:mod:`~rigctl.assess.decay`, :mod:`~rigctl.assess.bounce`).
Figures and HTML pages: :mod:`~rigctl.assess.plots` (matplotlib, optional)."""

from rigctl.assess.measures import (
    AxleMeasures,
    ForceAssessment,
    assess_wheel_forces,
    axle_measures,
    force_spectrum,
)
from rigctl.assess.wheelforce import WheelForces, post_acceleration, wheel_forces

__all__ = [
    "AxleMeasures",
    "ForceAssessment",
    "WheelForces",
    "assess_wheel_forces",
    "axle_measures",
    "force_spectrum",
    "post_acceleration",
    "wheel_forces",
]
