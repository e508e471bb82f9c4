"""Calibration of analog channels: volts to engineering units and back.

A :class:`Calibration` is built from :class:`rigctl.config.CalibrationConfig`:

``linear``
    ``value = gain * volts + offset``; the inverse is exact.
``polynomial``
    ``value = sum(c[i] * volts**i)`` (ascending powers, as a sensor
    calibration sheet lists them). The inverse exists only where the
    polynomial is strictly monotonic, which is checked over the whole
    ``volts_range`` when the calibration is built (the roots of the
    derivative must lie outside the range); it is computed numerically: an
    interpolated first guess on a dense table, polished by Newton steps.

Conversions to volts are limited to ``volts_range`` (a DAC cannot leave it)
and report which values had to be clamped.
"""

from __future__ import annotations

import numpy as np
from numpy.polynomial import polynomial as P

from rigctl.config import CalibrationConfig
from rigctl.errors import ConfigError

__all__ = ["Calibration", "CalibrationSet", "default_calibration"]

#: Points of the table that seeds the numeric inverse of a polynomial.
_TABLE_POINTS = 4097
#: Newton steps after the table guess (quadratic convergence from ~1e-7 V).
_NEWTON_STEPS = 3


class Calibration:
    """Conversion between volts and engineering units for one channel.

    Parameters
    ----------
    config : CalibrationConfig
        Type, coefficients and the converter's voltage range (V).
    name : str
        Channel name, used in error messages.

    Raises
    ------
    ConfigError
        A polynomial that is not strictly monotonic over ``volts_range``
        (so it has no unique inverse), naming the channel and where the
        slope changes sign.
    """

    def __init__(self, config: CalibrationConfig, name: str = "channel") -> None:
        self.config = config
        self.name = name
        self.volts_range = (float(config.volts_range[0]), float(config.volts_range[1]))
        lo, hi = self.volts_range
        if config.type == "linear":
            self.coefficients = np.array([config.offset, config.gain], dtype=float)
        elif config.coefficients is None:
            raise ConfigError(f"calibration of {name!r}: a polynomial needs coefficients")
        else:
            self.coefficients = (
                np.trim_zeros(np.asarray(config.coefficients, dtype=float), "b")
                if any(config.coefficients)
                else np.zeros(1)
            )
        self._slope_coefficients = P.polyder(self.coefficients)
        self._check_monotonic()
        ends = P.polyval(np.array([lo, hi]), self.coefficients)
        self.increasing = bool(ends[1] > ends[0])
        #: Engineering values at the ends of ``volts_range`` (low, high).
        self.units_range = (float(ends.min()), float(ends.max()))
        if self.is_linear:
            self._table_units = self._table_volts = None
        else:
            volts = np.linspace(lo, hi, _TABLE_POINTS)
            units = P.polyval(volts, self.coefficients)
            if not self.increasing:
                volts, units = volts[::-1], units[::-1]
            self._table_volts, self._table_units = volts, units

    @property
    def is_linear(self) -> bool:
        return self.coefficients.size <= 2

    def _check_monotonic(self) -> None:
        lo, hi = self.volts_range
        slope = self._slope_coefficients
        if not np.any(slope):
            raise ConfigError(
                f"calibration of {self.name!r}: constant over volts_range [{lo:g}, {hi:g}] V, "
                f"so volts cannot be recovered from values"
            )
        if slope.size > 1:
            roots = P.polyroots(slope)
            real = roots[np.abs(roots.imag) <= 1e-9 * np.maximum(1.0, np.abs(roots.real))].real
            inside = real[(real > lo) & (real < hi)]
            if inside.size:
                raise ConfigError(
                    f"calibration of {self.name!r}: polynomial {self.coefficients.tolist()} is not "
                    f"strictly monotonic over volts_range [{lo:g}, {hi:g}] V (its slope is zero "
                    f"at {', '.join(f'{v + 0.0:.4g}' for v in np.sort(inside))} V); narrow the "
                    f"range or fix the coefficients"
                )

    # -- conversions -------------------------------------------------------------------

    def to_units(self, volts: np.ndarray | float) -> np.ndarray:
        """Engineering value of a voltage (V), element-wise."""
        return P.polyval(np.asarray(volts, dtype=float), self.coefficients)

    def to_volts(self, units: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Voltage (V) that gives the engineering value, limited to ``volts_range``.

        Returns
        -------
        volts : numpy.ndarray
            The voltages (V); NaN input gives NaN.
        clamped : numpy.ndarray of bool
            True where the value lay outside :attr:`units_range` and the
            voltage was limited to the end of the range.
        """
        u = np.asarray(units, dtype=float)
        lo_u, hi_u = self.units_range
        clamped = (u < lo_u) | (u > hi_u)
        u_c = np.clip(u, lo_u, hi_u)
        lo, hi = self.volts_range
        if self.is_linear:
            offset, gain = self.coefficients
            volts = (u_c - offset) / gain
        elif self._table_units is None or self._table_volts is None:
            raise RuntimeError(f"calibration of {self.name!r}: no inverse table")
        else:
            volts = np.interp(u_c, self._table_units, self._table_volts)
            for _ in range(_NEWTON_STEPS):
                slope = P.polyval(volts, self._slope_coefficients)
                volts = np.clip(volts - (P.polyval(volts, self.coefficients) - u_c) / slope, lo, hi)
        return np.clip(volts, lo, hi), clamped


def default_calibration(
    value_range: tuple[float, float], volts_range=(-10.0, 10.0), name: str = "channel"
) -> Calibration:
    """Linear calibration that maps ``value_range`` onto ``volts_range``
    (used by the simulated DAQ for channels whose config gives none)."""
    (u_lo, u_hi), (v_lo, v_hi) = value_range, volts_range
    gain = (u_hi - u_lo) / (v_hi - v_lo)
    return Calibration(
        CalibrationConfig(
            type="linear", gain=gain, offset=u_lo - gain * v_lo, volts_range=(v_lo, v_hi)
        ),
        name,
    )


class CalibrationSet:
    """The calibrations of several channels, converting whole blocks at once.

    Linear channels (the usual case) are converted in one vectorised
    operation over ``(n_channels, n_samples)``; polynomial ones one by one.
    Called in the real-time loop, so it allocates only its outputs.

    Parameters
    ----------
    calibrations : sequence of Calibration
        One per channel, in channel order.
    """

    def __init__(self, calibrations) -> None:
        self.calibrations = list(calibrations)
        cals = self.calibrations
        self.volts_low = np.array([c.volts_range[0] for c in cals])[:, None]
        self.volts_high = np.array([c.volts_range[1] for c in cals])[:, None]
        self.units_low = np.array([c.units_range[0] for c in cals])[:, None]
        self.units_high = np.array([c.units_range[1] for c in cals])[:, None]
        self._linear = np.array([c.is_linear for c in cals])
        self._poly = [i for i, c in enumerate(cals) if not c.is_linear]
        self._offset = np.array([c.coefficients[0] if c.is_linear else 0.0 for c in cals])[:, None]
        self._gain = np.array([c.coefficients[1] if c.is_linear else 1.0 for c in cals])[:, None]

    def __len__(self) -> int:
        return len(self.calibrations)

    def __getitem__(self, i: int) -> Calibration:
        return self.calibrations[i]

    def __iter__(self):
        return iter(self.calibrations)

    @property
    def increasing(self) -> np.ndarray:
        """(n_channels, 1) True where the value rises with the voltage."""
        return np.array([c.increasing for c in self.calibrations])[:, None]

    def to_units(self, volts: np.ndarray) -> np.ndarray:
        """Engineering values of ``volts`` (n_channels, n)."""
        out = volts * self._gain + self._offset
        for i in self._poly:
            out[i] = self.calibrations[i].to_units(volts[i])
        return out

    def to_volts(self, units: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Voltages (V) of ``units`` (n_channels, n), limited to each range,
        and a mask of the values that had to be clamped."""
        clamped = (units < self.units_low) | (units > self.units_high)
        volts = (np.clip(units, self.units_low, self.units_high) - self._offset) / self._gain
        for i in self._poly:
            volts[i] = self.calibrations[i].to_volts(units[i])[0]
        np.clip(volts, self.volts_low, self.volts_high, out=volts)
        return volts, clamped
