"""The simulated rig's sensors: which physical quantity each configured
channel measures, and the imperfections of a real sensor chain (white
noise, offset, ADC quantisation over the channel's range, saturation at the
range).

Channel -> quantity: an actuator's ``position_channel`` and ``force_channel``
(from the rig's actuator table) read that post's position and load cell;
channels of kind ``lvdt`` read the front/middle/rear suspension deflection
and channels of kind ``accel`` the middle/rear axle acceleration, or the
post's (platen's) when the name says ``post`` or ``platen``, by the axle
named in the channel name (``front``, ``middle``, ``rear``) or else by their
order. A channel's ``measures`` setting names its quantity explicitly
(``axle_accel``, ``post_accel``, or ``tyre_force``: the true tyre force, a
test's truth). Any other channel reads NaN (the sim has nothing to measure
there). LVDTs read the deflection from the static ride height (zeroed at
rest, as a lab zeroes them); accelerometers read the motion without gravity;
load cells read the static plus dynamic wheel force and the platen's inertia
(see :mod:`drivers.sim.linear`).

The noise comes from one seeded generator in fixed chunks, consumed row by
row, so a run gives bit-identical readings whether it is exchanged sample by
sample or in blocks of any size.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import numpy as np
import numpy.typing as npt

from drivers.sim.settings import SimSettings
from rigctl.config import ChannelConfig, RigConfig
from rigctl.errors import ConfigError

__all__ = ["DEFAULT_NOISE_STD", "NoiseStream", "Quantity", "SensorChain", "resolve_quantities"]

#: Default white-noise standard deviation per channel kind (channel unit):
#: a good LVDT (20 um), a 500 kN load cell (50 N), the servo controller's
#: position transducer (5 um), an ICP accelerometer (0.05 m/s^2).
DEFAULT_NOISE_STD = {"lvdt": 2e-5, "load": 50.0, "actuator": 5e-6, "accel": 0.05}

_AXLES = ("front", "middle", "rear")
#: An accelerometer whose name holds one of these is on a post (its platen).
_ON_POST = ("post", "platen")
#: ``measures`` settings -> Quantity kind.
_MEASURES = {"axle_accel": "accel", "post_accel": "post_accel", "tyre_force": "tyre_force"}


@dataclass(frozen=True)
class Quantity:
    """What a channel measures: ``kind`` in ``lvdt`` (index = axle 0..2),
    ``actuator``, ``load``, ``accel`` (axle), ``post_accel``, ``tyre_force``
    (index = post 0..1), or ``none``."""

    kind: str
    index: int = 0


def _by_axle(names: list[str], axles: tuple[str, ...], kind: str) -> dict[str, int]:
    out: dict[str, int] = {}
    free = list(range(len(axles)))
    pending = []
    for name in names:
        hit = [i for i, a in enumerate(axles) if a in name.lower()]
        if len(hit) == 1 and hit[0] in free:
            out[name] = hit[0]
            free.remove(hit[0])
        else:
            pending.append(name)
    for name in pending:
        if not free:
            raise ConfigError(
                f"sim: more {kind} channels than axles it can measure "
                f"({', '.join(axles)}): {', '.join(names)}"
            )
        out[name] = free.pop(0)
    return out


def resolve_quantities(rig: RigConfig, settings: SimSettings | None = None) -> list[Quantity]:
    """The quantity behind every measured channel of ``rig``, in channel order
    (``settings.sensors[...].measures`` overriding what kind and name say).

    Raises
    ------
    ConfigError
        When the rig does not have exactly two actuators (the middle and rear
        posts) or has more LVDT/accelerometer channels than axles.
    """
    if len(rig.actuators) != 2:
        raise ConfigError(
            f"sim: the simulated rig has two posts (middle and rear axles); the rig "
            f"configures {len(rig.actuators)} actuators "
            f"({', '.join(a.name for a in rig.actuators)})"
        )
    position = {a.position_channel: j for j, a in enumerate(rig.actuators)}
    force = {a.force_channel: j for j, a in enumerate(rig.actuators)}
    lvdt = _by_axle([c.name for c in rig.channels if c.kind == "lvdt"], _AXLES, "lvdt")
    told = {
        n: s.measures
        for n, s in (settings.sensors if settings else {}).items()
        if s.measures is not None
    }
    fixed = sorted(set(told) & (set(position) | set(force)))
    if fixed:
        raise ConfigError(
            f"driver.settings.sensors: {', '.join(fixed)} is an actuator's position or force "
            f"channel; its quantity is fixed (measures applies to other channels)"
        )

    def says(c: ChannelConfig) -> str | None:
        if c.name in told:
            return told[c.name]
        if c.kind == "accel" and c.name not in position and c.name not in force:
            return "post_accel" if any(w in c.name.lower() for w in _ON_POST) else "axle_accel"
        return None

    measured = {
        m: _by_axle([c.name for c in rig.channels if says(c) == m], _AXLES[1:], m)
        for m in _MEASURES
    }
    out = []
    for c in rig.channels:
        m = says(c)
        if m is not None:
            out.append(Quantity(_MEASURES[m], measured[m][c.name]))
        elif c.name in position:
            out.append(Quantity("actuator", position[c.name]))
        elif c.name in force:
            out.append(Quantity("load", force[c.name]))
        elif c.name in lvdt:
            out.append(Quantity("lvdt", lvdt[c.name]))
        else:
            out.append(Quantity("none"))
    return out


class NoiseStream:
    """Rows of white noise (standard normal times ``std`` per column) from a
    seeded generator, drawn in fixed chunks so that the sequence does not
    depend on how the caller splits its reads."""

    def __init__(self, rng: np.random.Generator, std: np.ndarray, chunk: int = 4096) -> None:
        self._rng = rng
        self._std = np.asarray(std, dtype=float)
        self._chunk = chunk
        self._refill()

    def _refill(self) -> None:
        self._buf = self._rng.standard_normal((self._chunk, self._std.shape[0])) * self._std
        self._pos = 0
        # the generator just after this chunk, for restore(): one state copy
        # per chunk instead of one per snapshot
        self._after = self._rng.bit_generator.state

    def snapshot(self) -> tuple:
        """Where the stream is (for :meth:`restore`)."""
        return self._buf, self._pos, self._after

    def restore(self, snap: tuple) -> None:
        """Back to a :meth:`snapshot`: the same rows follow, bit for bit."""
        buf, self._pos, after = snap
        if buf is not self._buf:  # chunks were drawn since: rewind the generator too
            self._buf, self._after = buf, after
            self._rng.bit_generator.state = after

    def take(self, n: int) -> np.ndarray:
        """The next ``n`` rows (a view when they lie in one chunk)."""
        if self._pos + n <= self._chunk:
            out = self._buf[self._pos : self._pos + n]
            self._pos += n
            return out
        parts = []
        while n > 0:
            if self._pos == self._chunk:
                self._refill()
            m = min(n, self._chunk - self._pos)
            parts.append(self._buf[self._pos : self._pos + m])
            self._pos += m
            n -= m
        return np.concatenate(parts)

    def take_row(self) -> np.ndarray:
        """The next row (real-time path)."""
        if self._pos == self._chunk:
            self._refill()
        self._pos += 1
        return self._buf[self._pos - 1]


class SensorChain:
    """Noise, offset, quantisation and saturation of every channel.

    Parameters
    ----------
    rig : RigConfig
        Channel kinds and ranges.
    settings : SimSettings
        ``noise`` (on/off or scale), ``sensors`` (per channel), ``default_bits``.
    rng : numpy.random.Generator
        The plant's seeded generator.

    Attributes
    ----------
    offset : numpy.ndarray, shape (n_channels,)
        Constant offsets (channel units); the plant adds them with the true values.
    gain : numpy.ndarray, shape (n_channels,)
        Factors on the true values (1: a correctly calibrated sensor); the
        plant scales its readings by them before adding the offsets.
    """

    def __init__(self, rig: RigConfig, settings: SimSettings, rng: np.random.Generator) -> None:
        names = [c.name for c in rig.channels]
        unknown = sorted(set(settings.sensors) - set(names))
        if unknown:
            raise ConfigError(
                f"driver.settings.sensors names unknown channels {unknown}; channels are "
                f"{', '.join(names)}"
            )
        n = len(names)
        scale = settings.noise_scale
        self.noise_std = np.zeros(n)
        self.offset = np.zeros(n)
        self.gain = np.ones(n)
        lo = np.full(n, -np.inf)
        hi = np.full(n, np.inf)
        lsb = np.zeros(n)
        for i, c in enumerate(rig.channels):
            s = settings.sensors.get(c.name)
            std = s.noise_std if s is not None and s.noise_std is not None else None
            if std is None:
                std = DEFAULT_NOISE_STD.get(c.kind, 0.0)
            self.noise_std[i] = std * scale
            self.offset[i] = s.offset if s is not None else 0.0
            self.gain[i] = s.gain if s is not None else 1.0
            bits = s.bits if s is not None and s.bits is not None else settings.default_bits
            if c.range is not None:
                lo[i], hi[i] = c.range
                if bits > 0:
                    lsb[i] = (c.range[1] - c.range[0]) / 2.0**bits
        self.low, self.high = lo, hi
        self.lsb = lsb
        self._quantised = lsb > 0
        self._any_quantised = bool(self._quantised.any())
        self._all_quantised = bool(self._quantised.all())
        # ADC codes 0 .. 2**bits span the range; a reading beyond saturates
        self._q_low = np.where(self._quantised, lo, 0.0)
        self._lsb = np.where(self._quantised, lsb, 1.0)
        self._inv_lsb = 1.0 / self._lsb
        self._codes = np.where(self._quantised, (hi - lo) / self._lsb, np.inf)
        codes = np.unique(self._codes)
        self._one_code_range = float(codes[0]) if self._all_quantised and codes.size == 1 else None
        self._ranged_plain = ~self._quantised & np.isfinite(lo)
        self._any_ranged_plain = bool(self._ranged_plain.any())
        self._noisy = bool(np.any(self.noise_std > 0))
        self.noise = NoiseStream(rng, self.noise_std)

    def apply(self, values: np.ndarray) -> np.ndarray:
        """Turn true values (n, n_channels) into readings, in place.

        Returns
        -------
        numpy.ndarray of bool, shape (n,)
            True where a reading saturated at its range (OUT_OF_RANGE).
        """
        saturated = np.zeros(values.shape, dtype=bool)
        if self._noisy:
            values += self.noise.take(values.shape[0])
        if self._any_quantised:
            # the same operations, in the same order, as apply_one: bit-identical
            codes = (values - self._q_low) * self._inv_lsb
            np.rint(codes, out=codes)
            saturated |= self._quantised & ((codes < 0.0) | (codes > self._codes))
            np.clip(codes, 0.0, self._codes, out=codes)
            codes *= self._lsb
            codes += self._q_low
            np.copyto(values, codes, where=self._quantised)
        if self._any_ranged_plain:
            plain = self._ranged_plain & ((values < self.low) | (values > self.high))
            if plain.any():
                saturated |= plain
                np.copyto(values, np.clip(values, self.low, self.high), where=plain)
        # numpy's stub allows a scalar for any reduction; one axis of a 2-D array is an array
        return cast(npt.NDArray[np.bool_], saturated.any(axis=1))

    def apply_one(self, values: np.ndarray) -> bool:
        """:meth:`apply` for one reading (n_channels,), in place (real-time
        path); returns True when a reading saturated."""
        codes = self._one_code_range
        if codes is None:
            return bool(self.apply(values.reshape(1, -1))[0])
        if self._noisy:
            values += self.noise.take_row()
        values -= self._q_low
        values *= self._inv_lsb
        np.rint(values, out=values)
        as_floats = values.tolist()  # cheaper than numpy's reductions on 9 values
        saturated = min(as_floats) < 0.0 or max(as_floats) > codes
        if saturated:
            np.clip(values, 0.0, codes, out=values)
        values *= self._lsb
        values += self._q_low
        return saturated
