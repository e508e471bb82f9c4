"""What every configuration model shares: the strict base model (unknown keys
and non-finite numbers refused) and the physical upper bounds past which a
value is a typo or a unit slip, never a rig."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict

__all__ = [
    "MAX_BAND_HZ",
    "MAX_DURATION_S",
    "MAX_ENGINEERING_VALUE",
    "MAX_RAMP_S",
    "MAX_RECORD_VALUES",
    "ConfigModel",
    "check_band",
    "check_triple",
]


class ConfigModel(BaseModel):
    """Base of every configuration model: unknown keys, NaN and infinity are errors."""

    # No NaN or infinity anywhere: every number of a rig is finite and bounded.
    model_config = ConfigDict(
        extra="forbid", validate_assignment=True, frozen=False, allow_inf_nan=False
    )


# Physical upper bounds. A value past one of these is a typo or a unit slip
# (1e308 s, mm for m), never a rig: refused here, before it overflows a ramp
# or asks for a 75 GiB buffer. Generous for a heavy-vehicle shaker rig.
#: Longest ramp in or out the configuration may imply (s).
MAX_RAMP_S = 600.0
#: Longest excitation or drive duration of a procedure (s).
MAX_DURATION_S = 3600.0
#: Highest frequency of any band (Hz): above the fastest rig's Nyquist rate.
MAX_BAND_HZ = 1000.0
#: Largest magnitude of a calibration coefficient or a sensor range value.
MAX_ENGINEERING_VALUE = 1e12


#: Most float64 values one recording of a procedure may hold (2 GiB).
MAX_RECORD_VALUES = 2**28


def check_triple(name: str, unit: str, v: Any, lo: float, hi: float, *, lo_open: bool) -> None:
    """Refuse a front/middle/rear value outside ``lo`` (open or closed) to ``hi`` (``unit``)."""
    for axle, x in zip(("front", "middle", "rear"), v, strict=True):
        ok = (lo < x if lo_open else lo <= x) and x <= hi
        if not ok:
            op = "<" if lo_open else "<="
            raise ValueError(f"{axle} {name} must be {lo:g} {op} value <= {hi:g} {unit}, got {x}")


def check_band(v: tuple[float, float]) -> tuple[float, float]:
    """Refuse a band (Hz) that is not ``0 <= low < high <= MAX_BAND_HZ``; return it."""
    if not 0 <= v[0] < v[1] <= MAX_BAND_HZ:
        raise ValueError(
            f"band must be (low, high) Hz with 0 <= low < high <= {MAX_BAND_HZ:g}, got {list(v)}"
        )
    return v
