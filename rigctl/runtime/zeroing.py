"""Zeroing at rest: the rig held still while every LVDT and load channel is
read, their means (the offsets) and noise measured, and a drifting or dead
channel refused before anything moves.

Why
    An LVDT reads its deflection plus whatever offset its mounting gives it;
    the drive iteration wants deflections from ride height (the target is a
    deflection from ride height, and the ``newton`` update's spring law cubes
    them, so an offset moves the result; ``docs/notes/iterate-judged.md``).
    A load cell under a post reads, at rest, the static wheel
    load, the reference for tyre lift-off and for road-friendliness figures.
    The mean at rest gives both. A channel whose reading moves while
    nothing moves (a vehicle still settling on its springs, a loose core, a
    warming amplifier) gives no offset worth subtracting.

What
    :func:`read_at_rest` holds an INACTIVE driver (its actuators held,
    nothing commanded) for ``duration_s`` on the rig's clock, reads every
    measured channel each cycle, and returns per channel the mean, the noise
    standard deviation (about a straight-line fit, so a drift does not pass
    for noise) and the drift (mean of the last third minus the mean of the
    first third). It refuses with :class:`ZeroingError` (an
    :class:`~rigctl.errors.InputError`: exit 2 from the CLI) when a judged
    channel reads a non-finite value, when the driver reports a fault, or
    when a drift exceeds ``drift_limit`` noise standard deviations. The
    driver is never activated, so nothing moves.

    :func:`rest_statistics` is the same judgement on readings already taken
    (pure numerics); :func:`read_rest_rows` takes them from a rig held at
    rest elsewhere (the supervised hold of a real-time process, through a
    :data:`RestRows` callable), for a caller with no driver object of its
    own; :class:`RestReading` stores into and reads from a session's JSON.

Used by the iteration session before identification (the offsets are kept
in ``session.json`` and reused on resume); free of CLI code so a bring-up
command and a long-running service can reuse it.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from rigctl.errors import DriverStateError, InputError

if TYPE_CHECKING:
    from drivers.base import RigDriver
    from rigctl.config import RigConfig
    from rigctl.runtime.clock import Clock

__all__ = [
    "DEFAULT_DRIFT_LIMIT",
    "DEFAULT_DURATION_S",
    "MIN_SAMPLES",
    "ChannelRest",
    "RestReading",
    "RestRows",
    "RestSource",
    "ZeroingError",
    "channel_rest",
    "read_at_rest",
    "read_rest_rows",
    "rest_statistics",
]

logger = logging.getLogger(__name__)

#: Default time held at rest (s).
DEFAULT_DURATION_S = 2.0
#: Default refusal threshold: drift in noise standard deviations. With white
#: noise and 2000 samples the drift's own scatter is 0.055 sigma, so 1 sigma
#: is some 18 standard errors: noise alone never trips it.
DEFAULT_DRIFT_LIMIT = 1.0
#: Fewest readings a zeroing accepts (a third of them per drift mean).
MIN_SAMPLES = 30
#: The channel kinds judged and zeroed by default.
ZEROED_KINDS = ("lvdt", "load")

#: ``rows(frames)``: ``frames`` readings of every channel of the rig (in the
#: rig's order) with the rig held at rest and supervised, evenly spaced, as an
#: array of shape (frames, n_channels); raises
#: :class:`~rigctl.errors.SafetyError` when the hold trips.
RestRows = Callable[[int], np.ndarray]


@dataclass(frozen=True)
class RestSource:
    """Readings of a rig held at rest elsewhere (no driver object here).

    Attributes
    ----------
    rows : RestRows
        Takes the readings (see :data:`RestRows`).
    period_s : float
        Time between two rows (s), e.g. the hold's ``service.hold_period_s``.
    """

    rows: RestRows
    period_s: float


class ZeroingError(InputError):
    """The rig could not be zeroed at rest; nothing moved.

    Examples: an LVDT reading NaN (unplugged), a suspension still settling
    (its reading drifts by more than the noise), a driver in FAULT.
    """


@dataclass(frozen=True)
class ChannelRest:
    """One channel read at rest.

    Attributes
    ----------
    name, kind, unit : str
    mean : float
        Mean reading (channel unit): an LVDT's offset from ride height, a
        load cell's static wheel load.
    noise_std : float
        Standard deviation about a straight-line fit (channel unit).
    drift : float
        Mean of the last third minus the mean of the first third (channel unit).
    """

    name: str
    kind: str
    unit: str
    mean: float
    noise_std: float
    drift: float

    @property
    def drift_ratio(self) -> float:
        """``|drift| / noise_std`` (0 for a perfectly still, noiseless channel)."""
        if self.noise_std > 0:
            return abs(self.drift) / self.noise_std
        return 0.0 if self.drift == 0 else float("inf")

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "unit": self.unit,
            "mean": self.mean,
            "noise_std": self.noise_std,
            "drift": self.drift,
        }


@dataclass(frozen=True)
class RestReading:
    """What a zeroing measured.

    Attributes
    ----------
    duration_s : float
        Time held at rest (s).
    n_samples : int
    drift_limit : float
        The refusal threshold used (noise standard deviations).
    channels : dict of str to ChannelRest
        The judged channels, in the rig's order.
    """

    duration_s: float
    n_samples: int
    drift_limit: float
    channels: dict[str, ChannelRest] = field(default_factory=dict)

    def offsets(self, kinds: Sequence[str] = ("lvdt",)) -> dict[str, float]:
        """Channel -> mean at rest, for the channels of ``kinds``."""
        return {n: c.mean for n, c in self.channels.items() if c.kind in kinds}

    def to_dict(self) -> dict[str, Any]:
        return {
            "duration_s": self.duration_s,
            "n_samples": self.n_samples,
            "drift_limit": self.drift_limit,
            "channels": {n: c.to_dict() for n, c in self.channels.items()},
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RestReading:
        """The reading stored by :meth:`to_dict`.

        Raises
        ------
        InputError
            For a damaged record (missing keys, non-numeric values).
        """
        try:
            chans = {
                n: ChannelRest(
                    n,
                    str(c["kind"]),
                    str(c["unit"]),
                    float(c["mean"]),
                    float(c["noise_std"]),
                    float(c["drift"]),
                )
                for n, c in data["channels"].items()
            }
            return cls(
                float(data["duration_s"]), int(data["n_samples"]), float(data["drift_limit"]), chans
            )
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise InputError(f"damaged zeroing record: {exc!r}") from None

    def message(self) -> str:
        """One line for the operator: each channel's mean and noise."""
        parts = []
        for c in self.channels.values():
            scale, unit = (1e3, "mm") if c.unit == "m" else (1.0, c.unit)
            parts.append(
                f"{c.name} {scale * c.mean:.4g} {unit} (noise {scale * c.noise_std:.2g}"
                f", drift {scale * c.drift:+.2g})"
            )
        return f"zeroed at rest over {self.duration_s:g} s: " + ", ".join(parts)


def channel_rest(channel: Any, values: np.ndarray, sample_rate_hz: float) -> ChannelRest:
    """One channel's mean, noise and drift at rest (no judgement).

    Parameters
    ----------
    channel : Channel
        With ``name``, ``kind`` and ``unit``.
    values : numpy.ndarray, shape (n,)
        Finite readings (channel unit), ``n >= 3``, evenly spaced.
    sample_rate_hz : float
        Their rate (Hz).

    Returns
    -------
    ChannelRest
        The noise about a straight-line fit (so a drift does not pass for
        noise); the drift as the mean of the last third minus the first's.
    """
    y = np.asarray(values, dtype=float)
    n = len(y)
    t = np.arange(n) / sample_rate_hz
    third = max(1, n // 3)
    slope, icept = np.polyfit(t, y, 1)
    noise = float(np.std(y - (slope * t + icept)))
    drift = float(y[-third:].mean() - y[:third].mean())
    return ChannelRest(channel.name, channel.kind, channel.unit, float(y.mean()), noise, drift)


def rest_statistics(
    values: np.ndarray,
    channels: Sequence[Any],
    *,
    sample_rate_hz: float,
    drift_limit: float = DEFAULT_DRIFT_LIMIT,
) -> RestReading:
    """Judge readings taken at rest; see the module docstring.

    Parameters
    ----------
    values : numpy.ndarray, shape (n_samples, n_channels)
        The readings, one column per entry of ``channels``.
    channels : sequence of Channel
        With ``name``, ``kind`` and ``unit``.
    sample_rate_hz : float
    drift_limit : float
        Refuse when ``|drift| > drift_limit * noise_std``.

    Returns
    -------
    RestReading

    Raises
    ------
    ZeroingError
        For fewer than :data:`MIN_SAMPLES` readings, a non-finite reading
        (the channel, how many and when the first was) or a drift beyond the
        limit (the channel, the drift, the noise and the limit).
    """
    if not drift_limit > 0:
        raise ZeroingError(
            f"the drift limit must be > 0 noise standard deviations, got {drift_limit!r}"
        )
    x = np.asarray(values, dtype=float)
    if x.ndim != 2 or x.shape[1] != len(channels):
        raise ZeroingError(f"readings of shape {x.shape} do not match {len(channels)} channels")
    n = x.shape[0]
    if n < MIN_SAMPLES:
        raise ZeroingError(
            f"zeroing needs at least {MIN_SAMPLES} readings at rest, got {n} (hold the rig longer)"
        )
    for j, c in enumerate(channels):
        bad = ~np.isfinite(x[:, j])
        if bad.any():
            raise ZeroingError(
                f"channel {c.name!r} read a non-finite value at rest ({int(bad.sum())} of {n} "
                f"readings, the first at {np.argmax(bad) / sample_rate_hz:.3f} s): check the "
                f"sensor and its wiring; nothing moved"
            )
    out = {c.name: channel_rest(c, x[:, j], sample_rate_hz) for j, c in enumerate(channels)}
    reading = RestReading(n / sample_rate_hz, n, float(drift_limit), out)
    for c in out.values():
        if c.drift_ratio > drift_limit:
            raise ZeroingError(
                f"channel {c.name!r} drifted by {c.drift:.4g} {c.unit} while the rig was held "
                f"at rest ({c.drift_ratio:.3g} times its noise std {c.noise_std:.3g} {c.unit}, "
                f"limit {drift_limit:g}): is the vehicle still settling, or the sensor "
                f"loose? Wait and zero again; nothing moved"
            )
    return reading


def read_at_rest(
    rig: RigConfig,
    driver: RigDriver,
    *,
    duration_s: float = DEFAULT_DURATION_S,
    channels: Sequence[str] | None = None,
    drift_limit: float = DEFAULT_DRIFT_LIMIT,
    clock: str | Clock | None = None,
) -> RestReading:
    """Hold the rig at rest for ``duration_s``, read and judge the channels.

    Parameters
    ----------
    rig : RigConfig
    driver : RigDriver
        UNCONFIGURED (configured here) or INACTIVE; it is left INACTIVE and
        never activated.
    duration_s : float
        Time held at rest (s).
    channels : sequence of str, optional
        The channels to judge; default every LVDT and load channel of the rig.
    drift_limit : float
        See :func:`rest_statistics`.
    clock : {"virtual", "realtime"} or Clock, optional
        Paces the reading; default the clock the driver's capabilities give
        (:func:`rigctl.runtime.clock.clock_for`).

    Raises
    ------
    ZeroingError
        See :func:`rest_statistics`; also when the driver reports a fault
        while held, or a channel is not one of the driver's.
    DriverStateError
        When the driver is ACTIVE or in FAULT.
    CapabilityError
        When the driver cannot run on the clock asked for (nothing moved).
    """
    from drivers.base import State, Status
    from rigctl.runtime.clock import clock_for

    clk = clock_for(driver, clock)  # before configure: a refusal leaves the rig untouched
    if driver.state is State.UNCONFIGURED:
        driver.configure()
    if driver.state is not State.INACTIVE:
        raise DriverStateError(
            f"driver {driver.driver_name!r} is {driver.state.name}; zeroing needs it INACTIVE "
            f"(actuators held)" + (f" ({driver.fault_reason})" if driver.fault_reason else "")
        )
    if not duration_s > 0:
        raise ZeroingError(f"the zeroing time must be > 0 s, got {duration_s!r}")
    names = [c.name for c in driver.channels]
    wanted = (
        [c.name for c in driver.channels if c.kind in ZEROED_KINDS]
        if channels is None
        else list(channels)
    )
    missing = [c for c in wanted if c not in names]
    if missing:
        raise ZeroingError(
            f"cannot zero {', '.join(missing)}: not a channel of the rig ({', '.join(names)})"
        )
    cols = [names.index(c) for c in wanted]
    fs = float(rig.sample_rate_hz)
    n = max(MIN_SAMPLES, round(duration_s * fs))
    hold = np.array([a.home_m for a in rig.actuators], dtype=float)  # ignored while INACTIVE
    clk.start(1.0 / fs)
    values = np.empty((n, len(cols)))
    for i in range(n):
        clk.wait()
        frame = driver.exchange(hold)
        if frame.status.is_fault:
            bits = (frame.status & ~Status.HELD).describe()
            why = f" ({driver.fault_reason})" if driver.fault_reason else ""
            raise ZeroingError(
                f"driver {driver.driver_name!r} reports {bits}{why} while held "
                f"at rest for zeroing; nothing moved"
            )
        values[i] = frame.values[cols]
    reading = rest_statistics(
        values, [driver.channels[j] for j in cols], sample_rate_hz=fs, drift_limit=drift_limit
    )
    logger.info("%s", reading.message())
    return reading


def read_rest_rows(
    rig: RigConfig,
    source: RestSource,
    *,
    duration_s: float = DEFAULT_DURATION_S,
    drift_limit: float = DEFAULT_DRIFT_LIMIT,
) -> RestReading:
    """Zero from readings of a rig held at rest by someone else.

    The judgement of :func:`read_at_rest` (same channels, same refusals) on
    ``rows``, for a caller whose rig is held in another process (its
    supervised hold takes the readings; nothing is commanded here).

    Parameters
    ----------
    rig : RigConfig
        Its channels, in the order of the rows' columns.
    source : RestSource
        Where the readings at rest come from, and their period.
    duration_s : float
        Time held at rest (s): ``duration_s / source.period_s`` rows are read (at
        least :data:`MIN_SAMPLES`).
    drift_limit : float
        See :func:`rest_statistics`.

    Raises
    ------
    ZeroingError
        See :func:`rest_statistics`; also for a bad ``duration_s`` or
        period, or rows of the wrong shape.
    SafetyError
        What ``source.rows`` raised: the hold tripped while reading (a safety
        event, not a bad reading, so it is not turned into a refusal here).
    """
    if not duration_s > 0:
        raise ZeroingError(f"the zeroing time must be > 0 s, got {duration_s!r}")
    period_s = float(source.period_s)
    if not period_s > 0:
        raise ZeroingError(f"the rest reading period must be > 0 s, got {period_s!r}")
    n = max(MIN_SAMPLES, round(duration_s / period_s))
    x = np.asarray(source.rows(n), dtype=float)
    if x.ndim != 2 or x.shape != (n, len(rig.channels)):
        raise ZeroingError(
            f"the rest readings have shape {x.shape}, not ({n}, {len(rig.channels)}) "
            f"(frames, channels of rig {rig.name!r})"
        )
    cols = [i for i, c in enumerate(rig.channels) if c.kind in ZEROED_KINDS]
    reading = rest_statistics(
        x[:, cols],
        [rig.channels[i] for i in cols],
        sample_rate_hz=1.0 / period_s,
        drift_limit=drift_limit,
    )
    logger.info("%s", reading.message())
    return reading
