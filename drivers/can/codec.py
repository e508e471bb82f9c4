"""Encoding and decoding of the rig's CAN frames from the DBC description.

The DBC (``drivers/can/rig.dbc``, loaded with cantools) is the single source of
the layout: identifiers, bit positions, scale, offset and the physical range
of every signal. This module compiles it once into a :class:`RigCanCodec`
that the controller side (:class:`drivers.can.CanDriver`) and the rig side
(:class:`drivers.can.emulator.CanRigEmulator`) share, so both ends cannot
disagree about a bit.

The protocol (one rig cycle per setpoint):

``RigSetpoint`` (controller -> rig)
    One position setpoint per actuator, ``active`` and ``reset_request``
    bits, rolling ``counter``.
``RigFeedback*`` (rig -> controller)
    Every measured channel as a scaled integer; which frames exist follows
    from the signals (any rig frame that carries a configured channel).
    Raw ``-32768`` (the DBC's ``"invalid"`` value) means no valid reading.
``RigState`` (rig -> controller, after the feedback frames of a cycle)
    Rig state, the status word (bits of :class:`drivers.base.Status`), a
    fault code, the rig's sample index and ``setpoint_counter``: the counter
    of the setpoint the rig applied in that cycle (the echo lets the
    controller pair each setpoint with its response).
``ControllerHeartbeat`` / ``RigHeartbeat``
    Each side's state and a rolling counter, every heartbeat period.
``ControllerAbort``
    A reason code; the rig ramps home and latches FAULT.

Encoding never wraps: a value outside the DBC range is clamped to it and
reported, so a setpoint of 0.2 m on a +/-0.15 m signal is sent as 0.15 m,
not as a wrapped negative number.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import cast

import cantools
import numpy as np

from rigctl.errors import ConfigError

__all__ = [
    "MESSAGE_NAMES",
    "RIG_STATE_ACTIVE",
    "RIG_STATE_FAULT",
    "RIG_STATE_HELD",
    "FeedbackFrame",
    "RigCanCodec",
    "ScaledSignal",
]

#: Protocol messages the DBC must define (the feedback frames are found by signal).
MESSAGE_NAMES = {
    "setpoint": "RigSetpoint",
    "state": "RigState",
    "controller_heartbeat": "ControllerHeartbeat",
    "rig_heartbeat": "RigHeartbeat",
    "abort": "ControllerAbort",
}
#: Values of ``RigState.rig_state`` and ``RigHeartbeat.state``.
RIG_STATE_HELD, RIG_STATE_ACTIVE, RIG_STATE_FAULT = 0, 1, 2
#: Name of the rolling counter signal every protocol message carries.
COUNTER = "counter"
#: Choice name that marks the raw code of "no valid reading".
INVALID_CHOICE = "invalid"
#: Classic CAN payload limit (bytes).
CLASSIC_CAN_BYTES = 8
#: A signal's value names by raw code (cantools' ``Signal.choices``).
_Labels = Mapping[int, object]


@dataclass(frozen=True)
class ScaledSignal:
    """One numeric DBC signal: ``value = raw * scale + offset``.

    ``minimum``/``maximum`` are the DBC's physical range; ``raw_min``/``raw_max``
    what the bit field can hold; ``invalid_raw`` the code reserved for "no
    valid reading" (excluded from the encodable raw range), or None.
    """

    name: str
    scale: float
    offset: float
    minimum: float
    maximum: float
    raw_min: int
    raw_max: int
    invalid_raw: int | None

    @classmethod
    def from_cantools(cls, sig: cantools.database.can.Signal) -> ScaledSignal:
        if sig.is_signed:
            raw_min, raw_max = -(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1
        else:
            raw_min, raw_max = 0, (1 << sig.length) - 1
        invalid = None
        for raw, label in (sig.choices or {}).items():
            if str(label) == INVALID_CHOICE:
                invalid = int(raw)
        # The invalid code sits at an end of the raw range; keep it out of reach.
        if invalid == raw_min:
            raw_min += 1
        elif invalid == raw_max:
            raw_max -= 1
        scale = float(sig.scale)
        offset = float(sig.offset)
        lo = raw_min * scale + offset
        hi = raw_max * scale + offset
        minimum = float(sig.minimum) if sig.minimum is not None else min(lo, hi)
        maximum = float(sig.maximum) if sig.maximum is not None else max(lo, hi)
        return cls(sig.name, scale, offset, minimum, maximum, raw_min, raw_max, invalid)

    @property
    def tolerance(self) -> float:
        """Half a raw step: a decoded edge value within it is still in range."""
        return 0.5 * abs(self.scale)

    def to_raw(self, value: float, *, clamp_to_range: bool = True) -> tuple[int, bool]:
        """Raw code of a physical value and whether it had to be limited.

        ``clamp_to_range`` limits to the DBC range (setpoints); otherwise only
        to what the bit field holds (measurements, so that the receiver sees
        an out-of-range value rather than a plausible one). NaN gives the
        invalid code when there is one, else the code of 0.
        """
        if math.isnan(value):
            if self.invalid_raw is not None:
                return self.invalid_raw, True
            value = 0.0
            limited = True
        else:
            limited = False
        if clamp_to_range:
            if value < self.minimum:
                value, limited = self.minimum, True
            elif value > self.maximum:
                value, limited = self.maximum, True
        raw = round((value - self.offset) / self.scale)
        if raw < self.raw_min:
            raw, limited = self.raw_min, True
        elif raw > self.raw_max:
            raw, limited = self.raw_max, True
        # Rounding of a value at the edge must not leave the physical range.
        if clamp_to_range:
            phys = raw * self.scale + self.offset
            if phys > self.maximum + 1e-12 * abs(self.maximum):
                raw -= 1 if self.scale > 0 else -1
            elif phys < self.minimum - 1e-12 * abs(self.minimum):
                raw += 1 if self.scale > 0 else -1
        return int(raw), limited

    def to_physical(self, raw: int) -> float:
        """Physical value of a raw code (NaN for the invalid code)."""
        if raw == self.invalid_raw:
            return math.nan
        return raw * self.scale + self.offset

    def in_range(self, value: float) -> bool:
        """Within the DBC range, to half a raw step (NaN is not)."""
        tol = self.tolerance
        return self.minimum - tol <= value <= self.maximum + tol


@dataclass(frozen=True)
class FeedbackFrame:
    """A rig frame carrying measured channels: ``slots[i] = (channel index, signal)``."""

    name: str
    frame_id: int
    message: cantools.database.can.Message
    slots: tuple[tuple[int, ScaledSignal], ...]


def _decode_raw(message: cantools.database.can.Message, data: bytes | bytearray) -> dict[str, int]:
    """The raw field values of one payload of ``message`` (no scaling, no choice names)."""
    # cantools annotates ``data`` as bytes but reads any bytes-like payload;
    # python-can hands frames over as bytearray.
    raw = message.decode(data, decode_choices=False, scaling=False)  # type: ignore[arg-type]
    if not isinstance(raw, dict):  # only container messages decode to a list
        raise ValueError(f"CAN message {message.name}: container messages are not supported")
    # Scaling and choices off: every value is the integer the DBC's bit field holds
    # (the rig's DBC declares no float signals).
    return cast(dict[str, int], raw)


def _require(db_path: Path, message: cantools.database.can.Message, signals: Sequence[str]) -> None:
    have = {s.name for s in message.signals}
    missing = [s for s in signals if s not in have]
    if missing:
        raise ConfigError(
            f"{db_path}: message {message.name} lacks signal(s) {', '.join(missing)} "
            f"(it has {', '.join(sorted(have))})"
        )


class RigCanCodec:
    """The compiled CAN layout of one rig.

    Parameters
    ----------
    dbc_path : path-like
        The DBC file.
    channel_signals : sequence of str
        DBC signal name of each measured channel, in the driver's channel order.
    setpoint_signals : sequence of str
        DBC signal name of each actuator's setpoint, in actuator order.

    Raises
    ------
    ConfigError
        The file cannot be read as DBC, a protocol message or signal is
        missing, a channel's signal appears in no rig frame (or in two), or a
        frame is longer than classic CAN allows.
    """

    def __init__(
        self,
        dbc_path: str | os.PathLike[str],
        channel_signals: Sequence[str],
        setpoint_signals: Sequence[str],
    ) -> None:
        path = Path(dbc_path)
        self.path = path
        try:
            db = cantools.database.load_file(str(path), database_format="dbc", strict=True)
        except FileNotFoundError:
            raise ConfigError(f"{path}: DBC file not found") from None
        except Exception as exc:  # cantools raises a variety of parse errors
            raise ConfigError(f"{path}: not a valid DBC file: {exc}") from None
        if not isinstance(db, cantools.database.can.Database):
            raise ConfigError(f"{path}: not a CAN database")
        self.db = db
        by_name = {m.name: m for m in db.messages}
        msgs = {}
        for role, name in MESSAGE_NAMES.items():
            if name not in by_name:
                raise ConfigError(
                    f"{path}: the rig protocol needs message {name!r}; the DBC defines "
                    f"{', '.join(sorted(by_name))}"
                )
            msgs[role] = by_name[name]
            _require(path, by_name[name], [COUNTER])
        for m in db.messages:
            if m.length > CLASSIC_CAN_BYTES or m.is_fd:
                raise ConfigError(
                    f"{path}: message {m.name} is {m.length} bytes; classic CAN allows at most 8"
                )
        self.setpoint_msg = msgs["setpoint"]
        self.state_msg = msgs["state"]
        self.controller_heartbeat_msg = msgs["controller_heartbeat"]
        self.rig_heartbeat_msg = msgs["rig_heartbeat"]
        self.abort_msg = msgs["abort"]
        _require(path, self.setpoint_msg, [*setpoint_signals, "active", "reset_request"])
        _require(
            path,
            self.state_msg,
            ["rig_state", "status", "fault_code", "sample_index", "setpoint_counter"],
        )
        _require(path, self.abort_msg, ["reason_code"])
        for m in (self.controller_heartbeat_msg, self.rig_heartbeat_msg):
            _require(path, m, ["state"])

        self.setpoint_signals = tuple(
            ScaledSignal.from_cantools(self.setpoint_msg.get_signal_by_name(s))
            for s in setpoint_signals
        )
        self.sample_index_bits = self.state_msg.get_signal_by_name("sample_index").length
        self.feedback = self._feedback_frames(path, db, list(channel_signals))
        self.n_channels = len(channel_signals)

    def _feedback_frames(self, path: Path, db, channel_signals: list[str]):
        protocol = {
            m.frame_id
            for m in (
                self.setpoint_msg,
                self.state_msg,
                self.abort_msg,
                self.controller_heartbeat_msg,
                self.rig_heartbeat_msg,
            )
        }
        where: dict[str, list[str]] = {s: [] for s in channel_signals}
        frames = []
        for m in sorted(db.messages, key=lambda m: m.frame_id):
            if m.frame_id in protocol:
                continue
            slots = []
            for sig in m.signals:
                if sig.name in where:
                    where[sig.name].append(m.name)
                    slots.append((channel_signals.index(sig.name), ScaledSignal.from_cantools(sig)))
            if slots:
                _require(path, m, [COUNTER])
                frames.append(FeedbackFrame(m.name, m.frame_id, m, tuple(slots)))
        for sig, found in where.items():
            if not found:
                raise ConfigError(
                    f"{path}: channel signal {sig!r} is in no rig feedback frame (set the "
                    f"channel's 'address' to its DBC signal name, or add it to the DBC)"
                )
            if len(found) > 1:
                raise ConfigError(f"{path}: channel signal {sig!r} is in several frames {found}")
        return tuple(frames)

    # -- identifiers -----------------------------------------------------------------

    @property
    def rig_to_controller_ids(self) -> tuple[int, ...]:
        """Frame identifiers the controller listens to."""
        return (
            *(f.frame_id for f in self.feedback),
            self.state_msg.frame_id,
            self.rig_heartbeat_msg.frame_id,
        )

    @property
    def controller_to_rig_ids(self) -> tuple[int, ...]:
        """Frame identifiers the rig listens to."""
        return (
            self.setpoint_msg.frame_id,
            self.controller_heartbeat_msg.frame_id,
            self.abort_msg.frame_id,
        )

    # -- controller -> rig -----------------------------------------------------------

    def encode_setpoints(
        self, setpoints: np.ndarray, counter: int, *, active: bool, reset_request: bool = False
    ) -> tuple[bytes, int]:
        """Payload of ``RigSetpoint`` and a bit mask of the actuators whose
        setpoint (m) was clamped to the DBC range (or was NaN)."""
        raw = {COUNTER: counter & 0xFF, "active": int(active), "reset_request": int(reset_request)}
        clamped = 0
        for i, sig in enumerate(self.setpoint_signals):
            raw[sig.name], limited = sig.to_raw(float(setpoints[i]))
            if limited:
                clamped |= 1 << i
        return self.setpoint_msg.encode(raw, scaling=False, strict=False), clamped

    def decode_setpoints(self, data: bytes | bytearray, out: np.ndarray) -> tuple[int, bool, bool]:
        """Fill ``out`` with the setpoints (m); return (counter, active, reset_request)."""
        raw = _decode_raw(self.setpoint_msg, data)
        for i, sig in enumerate(self.setpoint_signals):
            out[i] = sig.to_physical(raw[sig.name])
        return int(raw[COUNTER]), bool(raw["active"]), bool(raw["reset_request"])

    def encode_heartbeat(self, *, rig: bool, state: int, counter: int) -> bytes:
        msg = self.rig_heartbeat_msg if rig else self.controller_heartbeat_msg
        return msg.encode({"state": state, COUNTER: counter & 0xFF}, scaling=False, strict=False)

    def decode_heartbeat(self, data: bytes | bytearray, *, rig: bool) -> tuple[int, int]:
        """(state, counter) of a heartbeat payload."""
        msg = self.rig_heartbeat_msg if rig else self.controller_heartbeat_msg
        raw = _decode_raw(msg, data)
        return int(raw["state"]), int(raw[COUNTER])

    def encode_abort(self, reason_code: int, counter: int) -> bytes:
        return self.abort_msg.encode(
            {"reason_code": reason_code & 0xFF, COUNTER: counter & 0xFF},
            scaling=False,
            strict=False,
        )

    def abort_reason_name(self, reason_code: int) -> str:
        choices: _Labels = self.abort_msg.get_signal_by_name("reason_code").choices or {}
        return str(choices.get(reason_code, f"code {reason_code}"))

    def abort_reason_code(self, name: str) -> int:
        """The ``reason_code`` for a reason name (0, "unspecified", when unknown)."""
        choices: _Labels = self.abort_msg.get_signal_by_name("reason_code").choices or {}
        for code, label in choices.items():
            if str(label) == name:
                return int(code)
        return 0

    def decode_abort(self, data: bytes | bytearray) -> tuple[int, int]:
        raw = _decode_raw(self.abort_msg, data)
        return int(raw["reason_code"]), int(raw[COUNTER])

    # -- rig -> controller -----------------------------------------------------------

    def encode_feedback(self, values: np.ndarray, counter: int) -> list[tuple[int, bytes]]:
        """``(frame id, payload)`` of every feedback frame for one cycle of
        measurements (engineering units, driver channel order). Values beyond
        what the bit field holds saturate (they still decode out of range);
        NaN is sent as the invalid code."""
        out = []
        for f in self.feedback:
            raw = {COUNTER: counter & 0xFF}
            for idx, sig in f.slots:
                raw[sig.name] = sig.to_raw(float(values[idx]), clamp_to_range=False)[0]
            out.append((f.frame_id, f.message.encode(raw, scaling=False, strict=False)))
        return out

    def decode_feedback(
        self, frame: FeedbackFrame, data: bytes | bytearray, out: np.ndarray
    ) -> tuple[int, int, int]:
        """Decode one feedback frame into ``out`` (engineering units).

        Returns
        -------
        (counter, out_of_range, invalid) : tuple of int
            The rolling counter and bit masks over the frame's slots of values
            outside the DBC range and of invalid (NaN) readings.
        """
        raw = _decode_raw(frame.message, data)
        bad = invalid = 0
        for k, (idx, sig) in enumerate(frame.slots):
            value = sig.to_physical(raw[sig.name])
            out[idx] = value
            if math.isnan(value):
                invalid |= 1 << k
            elif not sig.in_range(value):
                bad |= 1 << k
        return int(raw[COUNTER]), bad, invalid

    def encode_state(
        self,
        *,
        rig_state: int,
        status: int,
        fault_code: int,
        sample_index: int,
        setpoint_counter: int,
        counter: int,
    ) -> bytes:
        return self.state_msg.encode(
            {
                "rig_state": rig_state,
                "status": int(status) & 0xFFFF,
                "fault_code": fault_code & 0xFF,
                "sample_index": sample_index & ((1 << self.sample_index_bits) - 1),
                "setpoint_counter": setpoint_counter & 0xFF,
                COUNTER: counter & 0xFF,
            },
            scaling=False,
            strict=False,
        )

    def decode_state(self, data: bytes | bytearray) -> dict[str, int]:
        raw = _decode_raw(self.state_msg, data)
        return {k: int(v) for k, v in raw.items()}

    def fault_code_name(self, code: int) -> str:
        choices: _Labels = self.state_msg.get_signal_by_name("fault_code").choices or {}
        return str(choices.get(code, f"code {code}"))

    def fault_code(self, name: str) -> int:
        choices: _Labels = self.state_msg.get_signal_by_name("fault_code").choices or {}
        for code, label in choices.items():
            if str(label) == name:
                return int(code)
        raise ConfigError(f"{self.path}: RigState.fault_code has no value named {name!r}")
