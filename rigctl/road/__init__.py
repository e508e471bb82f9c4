"""Road profiles, and the targets and drives the rig needs to reproduce them.

A *profile* is a :class:`~rigctl.signals.TimeHistory` on a distance axis:
``sample_rate`` in samples per metre, ``start_time`` the distance of the
first sample (m), ``metadata["axis"] == "distance"``, channels of kind
``road`` in m (what :func:`rigctl.io.read_time_history` returns for ERD and
distance-based CSV files, and what :func:`make_profile` builds).

The chain of the paper ("Calculating laboratory excitations from pavement
profiles") is:

1. :func:`remove_parabola`: a profilometer's double integration leaves a
   parabola; the paper subtracts a 2nd-order regression fit. Optionally
   :func:`band_pass` keeps a band of wavelengths.
2. :func:`profile_to_time`: distance to time at a constant speed,
   interpolated onto the rig's sample rate (the paper: 0.0496465 m spacing
   to 100 Hz).
3. :func:`target_from_road`: the on-road suspension deflections ``X_2, X_3``
   (the targets, EQs 15-17) and the EQ 24 shaker drives ``Y_F, Z_F``
   (the model's ``shaker_transfer(match="x2x3")``) from the front-wheel
   road input, filtered without wrap-around
   (:func:`rigctl.dsp.filtering.apply_frequency_response`).

:func:`wheel_inputs` gives the three axles' road inputs with the wheelbase
delays ``(alpha+beta) L / v`` and ``(alpha+gamma) L / v``, for on-road
simulation. :func:`iso8608_profile` synthesises ISO 8608 roads of classes
A to H (:data:`ISO8608_CLASSES`, :func:`iso8608_rms`).

Lead-in and lead-out (so that a drive never commands a step): the road
input is faded in and out over ``taper_s`` seconds of travel (raised
cosine), framed by ``settle_s`` seconds of level road at each end, by
default long enough for the body modes to decay to 0.1 % after the rear
wheel leaves the profile; finally the targets and drives are faded to zero
over the outer ``fade_s`` seconds, where they are already at that level. The
drive file therefore starts and ends at exactly zero with zero slope.

A speed that varies along the road (a time or distance to speed table,
:class:`SpeedProfile`, :func:`read_speed_table`) is accepted by
:func:`target_from_road` and :func:`wheel_inputs` in place of a constant one.

Modules: :mod:`~rigctl.road.profiles`, :mod:`~rigctl.road.iso8608`,
:mod:`~rigctl.road.speed`, :mod:`~rigctl.road.targets`; everything is
re-exported here.
"""

from rigctl.road.iso8608 import (
    ISO8608_BAND,
    ISO8608_CLASSES,
    N0_CYCLES_PER_M,
    iso8608_gd,
    iso8608_profile,
    iso8608_rms,
)
from rigctl.road.profiles import (
    band_pass,
    make_profile,
    profile_to_time,
    remove_parabola,
    wheel_inputs,
)
from rigctl.road.speed import SpeedProfile, read_speed_table
from rigctl.road.targets import settling_time, target_from_road

__all__ = [
    "ISO8608_BAND",
    "ISO8608_CLASSES",
    "N0_CYCLES_PER_M",
    "SpeedProfile",
    "band_pass",
    "iso8608_gd",
    "iso8608_profile",
    "iso8608_rms",
    "make_profile",
    "profile_to_time",
    "read_speed_table",
    "remove_parabola",
    "settling_time",
    "target_from_road",
    "wheel_inputs",
]
