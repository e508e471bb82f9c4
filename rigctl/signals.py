"""The time-history type: one container for targets, drives, responses, road
inputs and recordings.

A :class:`TimeHistory` is uniformly sampled: a sample rate (Hz), a tuple of
:class:`Channel` descriptions (name, unit, kind), the samples as a float64
array of shape ``(n_samples, n_channels)`` and free metadata. Every file
format in :mod:`rigctl.io` reads into and writes from it, and the same
:class:`Channel` description feeds the MCAP schema, the Zenoh payload and the
CLI tables, so they cannot drift apart.

Instances are immutable in spirit: methods return new objects and the sample
array is marked read-only.
"""

from __future__ import annotations

import datetime as _dt
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from rigctl.errors import SignalError

__all__ = ["CHANNEL_KINDS", "MAX_TIME_S", "Channel", "TimeHistory", "channel_statistics"]

#: Latest time (s) a time history may reach: MCAP stores times as unsigned
#: 64-bit nanoseconds, about 584 years. A sample interval that runs past it
#: (``DELTA_T = 3e9`` s over a few samples) is bad input, refused on reading.
MAX_TIME_S = (2**64 - 1) / 1e9

#: Kinds of channel. ``lvdt``: suspension deflection (m); ``load``: wheel
#: force at a load cell (N); ``actuator``: actuator position (m); ``accel``:
#: acceleration (m/s^2 or g); ``setpoint``: an actuator command or drive (m);
#: ``road``: road elevation (m); ``other``: anything else.
CHANNEL_KINDS = ("lvdt", "load", "actuator", "accel", "setpoint", "road", "other")


@dataclass(frozen=True)
class Channel:
    """Description of one channel.

    Parameters
    ----------
    name : str
        Unique name within a time history, e.g. ``"middle_lvdt"``.
    unit : str
        Engineering unit of the samples, e.g. ``"m"``, ``"N"``, ``"m/s^2"``.
    kind : str
        One of :data:`CHANNEL_KINDS`.
    description : str
        Free text (an RPC III ``DESC.CHAN_n``, a sensor serial number).
    """

    name: str
    unit: str = ""
    kind: str = "other"
    description: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise SignalError(f"channel name must be a non-empty string, got {self.name!r}")
        if self.kind not in CHANNEL_KINDS:
            raise SignalError(
                f"channel {self.name!r}: kind {self.kind!r} is not one of "
                f"{', '.join(CHANNEL_KINDS)}"
            )

    def to_dict(self) -> dict[str, str]:
        """The description as a plain dict (the form stored in MCAP and Zenoh)."""
        return {
            "name": self.name,
            "unit": self.unit,
            "kind": self.kind,
            "description": self.description,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Channel:
        """Build from :meth:`to_dict` output; unknown keys are an error."""
        allowed = {"name", "unit", "kind", "description"}
        extra = set(data) - allowed
        if extra:
            raise SignalError(f"channel description has unknown keys {sorted(extra)}")
        if "name" not in data:
            raise SignalError("channel description has no 'name'")
        return cls(
            name=str(data["name"]),
            unit=str(data.get("unit", "")),
            kind=str(data.get("kind", "other")),
            description=str(data.get("description", "")),
        )


def _as_channels(channels: Iterable[Channel | str]) -> tuple[Channel, ...]:
    out = tuple(c if isinstance(c, Channel) else Channel(str(c)) for c in channels)
    names = [c.name for c in out]
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise SignalError(f"duplicate channel names {dup}")
    return out


class TimeHistory:
    """Uniformly sampled multichannel time history.

    Parameters
    ----------
    sample_rate : float
        Samples per second (Hz), finite and > 0.
    channels : sequence of Channel or str
        One description per column of ``samples``; plain strings become
        channels of kind ``other`` with no unit.
    samples : array_like, shape (n_samples, n_channels)
        The data, converted to float64. A 1-D array is taken as one channel.
    metadata : mapping, optional
        Free key/values. ``source`` (where the data came from) and ``created``
        (ISO 8601 UTC) are filled in when absent.
    start_time : float, optional
        Time of the first sample (s). Default 0.
    allow_nonfinite : bool, optional
        Accept NaN/inf samples (a recording of a failing sensor must still be
        storable). Default False: non-finite samples raise.

    Raises
    ------
    SignalError
        For a bad rate, a shape that does not match the channels, duplicate
        names or non-finite samples.
    """

    __slots__ = ("_channels", "_index", "_samples", "metadata", "sample_rate", "start_time")

    def __init__(
        self,
        sample_rate: float,
        channels: Sequence[Channel | str],
        samples: Any,
        metadata: Mapping[str, Any] | None = None,
        *,
        start_time: float = 0.0,
        allow_nonfinite: bool = False,
    ) -> None:
        try:
            rate = float(sample_rate)
        except (TypeError, ValueError):
            raise SignalError(f"sample rate must be a number, got {sample_rate!r}") from None
        if not math.isfinite(rate) or rate <= 0:
            raise SignalError(f"sample rate must be finite and > 0 Hz, got {sample_rate!r}")
        chans = _as_channels(channels)
        try:
            data = np.array(samples, dtype=np.float64, copy=True)
        except (TypeError, ValueError) as exc:
            raise SignalError(f"samples are not numeric: {exc}") from None
        if data.ndim == 1:
            data = data.reshape(-1, 1)
        if data.ndim != 2:
            raise SignalError(
                f"samples must be 2-D (n_samples, n_channels), got shape {data.shape}"
            )
        if data.shape[1] != len(chans):
            raise SignalError(
                f"samples have {data.shape[1]} columns but {len(chans)} channels are described"
            )
        try:
            start = float(start_time)
        except (TypeError, ValueError):
            raise SignalError(f"start time must be a number (s), got {start_time!r}") from None
        if not math.isfinite(start):
            raise SignalError(f"start time must be finite, got {start_time!r}")
        reach = abs(start) + data.shape[0] / rate
        if not reach <= MAX_TIME_S:
            raise SignalError(
                f"the time axis reaches {reach:.4g} s (start {start:.6g} s, {data.shape[0]} "
                f"samples at {rate:.6g} Hz), past the {MAX_TIME_S:.4g} s that a recording's "
                "uint64 nanosecond times can hold"
            )
        if not allow_nonfinite and data.size and not np.isfinite(data).all():
            bad_row, bad_col = np.argwhere(~np.isfinite(data))[0]
            raise SignalError(
                f"channel {chans[bad_col].name!r} has a non-finite sample "
                f"({data[bad_row, bad_col]}) at t = {start + bad_row / rate:.6g} s"
            )
        data.setflags(write=False)
        self.sample_rate = rate
        self._channels = chans
        self._samples = data
        self._index = {c.name: i for i, c in enumerate(chans)}
        self.start_time = start
        meta = dict(metadata or {})
        meta.setdefault("source", "")
        meta.setdefault("created", _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"))
        self.metadata = meta

    # -- construction -------------------------------------------------------------

    @classmethod
    def from_time_column(
        cls,
        time: Any,
        channels: Sequence[Channel | str],
        samples: Any,
        metadata: Mapping[str, Any] | None = None,
        *,
        rtol: float = 1e-3,
    ) -> TimeHistory:
        """Build from an explicit time column (s), checking that it is
        strictly increasing and uniform within ``rtol`` of the mean step.

        Raises
        ------
        SignalError
            When the time column is too short, not monotonic or not uniform.
        """
        t = np.asarray(time, dtype=np.float64).ravel()
        if t.size < 2:
            raise SignalError("a time column needs at least 2 samples to define a sample rate")
        if not np.isfinite(t).all():
            raise SignalError("the time column has non-finite values")
        dt = np.diff(t)
        if (dt <= 0).any():
            i = int(np.argmax(dt <= 0))
            raise SignalError(
                f"time is not strictly increasing at sample {i + 1} (t = {t[i + 1]:.6g} s "
                f"after {t[i]:.6g} s)"
            )
        n_rows = np.shape(samples)[0] if np.ndim(samples) else 0
        if n_rows != t.size:
            raise SignalError(
                f"the time column has {t.size} values but the samples have {n_rows} rows"
            )
        step = (t[-1] - t[0]) / (t.size - 1)
        worst = float(np.max(np.abs(dt - step)))
        if worst > rtol * step:
            i = int(np.argmax(np.abs(dt - step)))
            raise SignalError(
                f"time is not uniformly sampled: step {dt[i]:.6g} s at sample {i + 1} vs mean "
                f"{step:.6g} s"
            )
        return cls(1.0 / step, channels, samples, metadata, start_time=float(t[0]))

    def replace(self, **changes: Any) -> TimeHistory:
        """A copy with some of ``sample_rate``, ``channels``, ``samples``,
        ``metadata``, ``start_time`` replaced."""
        args: dict[str, Any] = {
            "sample_rate": self.sample_rate,
            "channels": self._channels,
            "samples": self._samples,
            "metadata": self.metadata,
            "start_time": self.start_time,
        }
        unknown = set(changes) - set(args)
        if unknown:
            raise TypeError(f"replace() got unknown fields {sorted(unknown)}")
        args.update(changes)
        finite = np.isfinite(np.asarray(args["samples"], dtype=float)).all()
        return TimeHistory(
            args["sample_rate"],
            args["channels"],
            args["samples"],
            args["metadata"],
            start_time=args["start_time"],
            allow_nonfinite=not finite,
        )

    # -- shape and access ---------------------------------------------------------

    @property
    def samples(self) -> np.ndarray:
        """The samples, float64, shape ``(n_samples, n_channels)``, read-only."""
        return self._samples

    @property
    def channels(self) -> tuple[Channel, ...]:
        return self._channels

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self._channels)

    @property
    def n_samples(self) -> int:
        return int(self._samples.shape[0])

    @property
    def n_channels(self) -> int:
        return int(self._samples.shape[1])

    @property
    def dt(self) -> float:
        """Sample interval (s)."""
        return 1.0 / self.sample_rate

    @property
    def duration(self) -> float:
        """Length of the record, ``n_samples / sample_rate`` (s)."""
        return self.n_samples / self.sample_rate

    @property
    def time(self) -> np.ndarray:
        """Time of each sample (s), shape ``(n_samples,)``."""
        return self.start_time + np.arange(self.n_samples) / self.sample_rate

    def __len__(self) -> int:
        return self.n_samples

    def __repr__(self) -> str:
        return (
            f"TimeHistory({self.n_samples} samples x {self.n_channels} channels "
            f"[{', '.join(self.names)}] at {self.sample_rate:g} Hz, {self.duration:.6g} s)"
        )

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, TimeHistory):
            return NotImplemented
        return (
            self.sample_rate == other.sample_rate
            and self._channels == other._channels
            and self.start_time == other.start_time
            and self._samples.shape == other._samples.shape
            and bool(np.array_equal(self._samples, other._samples, equal_nan=True))
        )

    __hash__ = None  # type: ignore[assignment]

    def channel(self, name: str) -> Channel:
        """The description of channel ``name``."""
        return self._channels[self.index(name)]

    def index(self, name: str) -> int:
        """Column index of channel ``name``.

        Raises
        ------
        SignalError
            When there is no such channel (the message lists those there are).
        """
        try:
            return self._index[name]
        except KeyError:
            raise SignalError(
                f"no channel {name!r}; channels are {', '.join(self.names) or '(none)'}"
            ) from None

    def __getitem__(self, name: str) -> np.ndarray:
        """The samples of one channel, shape ``(n_samples,)``, read-only."""
        return self._samples[:, self.index(name)]

    def __contains__(self, name: object) -> bool:
        return name in self._index

    def select(self, names: Iterable[str]) -> TimeHistory:
        """A time history with only the named channels, in that order."""
        names = list(names)
        idx = [self.index(n) for n in names]
        return self.replace(
            channels=[self._channels[i] for i in idx], samples=self._samples[:, idx]
        )

    def rename(self, mapping: Mapping[str, str]) -> TimeHistory:
        """A copy with channels renamed by ``{old: new}``."""
        for old in mapping:
            self.index(old)
        chans = [
            Channel(mapping.get(c.name, c.name), c.unit, c.kind, c.description)
            for c in self._channels
        ]
        return self.replace(channels=chans)

    # -- time operations ----------------------------------------------------------

    def slice(self, t_start: float | None = None, t_stop: float | None = None) -> TimeHistory:
        """Samples with ``t_start <= t < t_stop`` (s, on the record's own time
        axis, which begins at :attr:`start_time`)."""

        def to_index(t: float | None, default: int) -> int:
            if t is None:
                return default
            # the tolerance keeps t = k/rate on sample k despite rounding
            return math.ceil((t - self.start_time) * self.sample_rate - 1e-9)

        i0 = to_index(t_start, 0)
        i1 = to_index(t_stop, self.n_samples)
        i0 = min(max(i0, 0), self.n_samples)
        i1 = min(max(i1, i0), self.n_samples)
        return self.replace(
            samples=self._samples[i0:i1], start_time=self.start_time + i0 / self.sample_rate
        )

    def concat(self, *others: TimeHistory) -> TimeHistory:
        """Join records end to end; all must share rate and channels."""
        parts = [self, *others]
        for o in others:
            if o.sample_rate != self.sample_rate:
                raise SignalError(
                    f"cannot concatenate records at {self.sample_rate:g} Hz and "
                    f"{o.sample_rate:g} Hz"
                )
            if o.channels != self.channels:
                raise SignalError(
                    f"cannot concatenate records with different channels: {self.names} vs {o.names}"
                )
        return self.replace(samples=np.concatenate([p.samples for p in parts], axis=0))

    def resample(self, sample_rate: float) -> TimeHistory:
        """Resample to ``sample_rate`` (Hz) with an anti-aliasing polyphase
        filter (:func:`scipy.signal.resample_poly`).

        The rate ratio is approximated by a fraction with denominator at most
        1000; the new rate is exactly ``sample_rate``.
        """
        from fractions import Fraction

        from scipy import signal

        new = float(sample_rate)
        if not math.isfinite(new) or new <= 0:
            raise SignalError(f"target sample rate must be finite and > 0 Hz, got {sample_rate!r}")
        if new == self.sample_rate:
            return self.replace()
        frac = Fraction(new / self.sample_rate).limit_denominator(1000)
        if frac.numerator == 0:
            raise SignalError(f"cannot resample {self.sample_rate:g} Hz to {new:g} Hz")
        if self.n_samples == 0:
            out = np.zeros((0, self.n_channels))
        else:
            # padtype="line" keeps offsets and trends from ringing at the ends.
            out = signal.resample_poly(
                self._samples, frac.numerator, frac.denominator, axis=0, padtype="line"
            )
        return self.replace(sample_rate=new, samples=out)

    # -- checks and statistics ----------------------------------------------------

    def validate(self) -> TimeHistory:
        """Raise :class:`SignalError` if any sample is non-finite; return self."""
        if self._samples.size and not np.isfinite(self._samples).all():
            row, col = np.argwhere(~np.isfinite(self._samples))[0]
            raise SignalError(
                f"channel {self._channels[col].name!r} has a non-finite sample at "
                f"t = {self.start_time + row / self.sample_rate:.6g} s"
            )
        return self

    def statistics(self, *, ddof: int = 1) -> dict[str, dict[str, float]]:
        """Per-channel max, min, mean, std and rms (see :func:`channel_statistics`)."""
        return {
            c.name: channel_statistics(self._samples[:, i], ddof=ddof)
            for i, c in enumerate(self._channels)
        }


def channel_statistics(x: Any, *, ddof: int = 1) -> dict[str, float]:
    """Max, min, mean, standard deviation and rms of a 1-D signal, NaN-aware
    (NaN samples are ignored).

    ``std`` is the sample standard deviation (``ddof=1``, divisor ``n - 1``)
    by default: that is the convention of the nCode statistics stored in RPC
    III headers (``NCODE_STAT1_CHAN_n``), checked against both real files in
    the test suite; pass ``ddof=0`` for the population value. With ``n <=
    ddof`` samples ``std`` is NaN.
    """
    a = np.asarray(x, dtype=np.float64)
    a = a[np.isfinite(a)]
    if a.size == 0:
        nan = float("nan")
        return {"max": nan, "min": nan, "mean": nan, "std": nan, "rms": nan}
    return {
        "max": float(a.max()),
        "min": float(a.min()),
        "mean": float(a.mean()),
        "std": float(a.std(ddof=ddof)) if a.size > ddof else float("nan"),
        "rms": float(np.sqrt(np.mean(a * a))),
    }
