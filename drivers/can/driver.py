"""The CAN driver: the controller side of the rig's CAN protocol.

Each :meth:`~drivers.base.RigDriver.exchange` sends one ``RigSetpoint``
frame and waits (up to ``rx_timeout_s``) for the rig's answer: the feedback
frames and the ``RigState`` frame whose ``setpoint_counter`` echoes the
setpoint just sent. The rig may answer each setpoint (lock-step) or run on
its own clock and apply the newest setpoint at its next tick; both give the
same pairing. Layout, scaling and ranges come from the DBC
(:mod:`drivers.can.codec`); the bus from the settings
(:mod:`drivers.can.settings`).

Nothing raises through ``exchange``. Conditions become status bits and a
reason in :attr:`CanDriver.status_reason`:

- ``COMM_LOST`` (and FAULT): no ``RigHeartbeat`` or no feedback for longer
  than the heartbeat timeout.
- ``SEQUENCE_ERROR``: a rolling counter of a rig frame skipped or went
  backwards, or a cycle's set of feedback frames was incomplete.
- ``FAULT``: a CAN error frame, a failing send or receive, or the rig
  reporting its own fault (the driver enters FAULT and sends an abort).
- ``OUT_OF_RANGE``: a decoded value outside its DBC range, or a setpoint
  clamped to the DBC range (never wrapped).
- ``SENSOR_FAULT``: the rig sent the "invalid" code for a reading (NaN).

The rig's own status bits (``RigState.status``) are passed through.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Mapping
from typing import Any

import can
import numpy as np

from drivers.base import Capabilities, Frame, RigDriver, State, Status
from drivers.can.codec import RIG_STATE_FAULT, RigCanCodec
from drivers.can.counters import RollingCounter
from drivers.can.settings import open_bus, parse_can_settings
from rigctl.errors import DriverError, DriverStateError

__all__ = ["CONTROLLER_STATE_CODES", "CanDriver"]

#: ``ControllerHeartbeat.state`` of each driver state.
CONTROLLER_STATE_CODES = {
    State.UNCONFIGURED: 0,
    State.INACTIVE: 1,
    State.ACTIVE: 2,
    State.FAULT: 3,
}


class CanDriver(RigDriver):
    """Rig driver over CAN (python-can bus, cantools DBC).

    Parameters
    ----------
    rig : RigConfig
        Channels and actuators. A channel's DBC signal is its ``address`` or,
        when empty, its name; an actuator's setpoint signal is its drive
        channel name.
    settings : mapping, optional
        See :class:`drivers.can.settings.CanSettings`.

    Raises
    ------
    ConfigError
        Bad settings, or a DBC that does not fit the rig's channels.
    """

    driver_name = "can"

    def __init__(self, rig, settings: Mapping[str, Any] | None = None) -> None:
        super().__init__(rig, settings)
        self.can_settings = parse_can_settings(self.settings)
        s = self.can_settings
        self.heartbeat_timeout_s = s.heartbeat_timeout_s or rig.safety.heartbeat_timeout_s
        self.rx_timeout_s = s.rx_timeout_s or max(2.0 * self.period_s, 0.005)
        # A rig on its own clock answers each setpoint at its next tick, so
        # waiting for the echo paces the loop by the rig's clock. Never
        # virtual time: even a lock-step rig (or the emulator) is a rig that
        # moves on the wall clock, so a loop that does not sleep would play
        # the drive faster than real time.
        # python-can's "virtual" bus exists only inside this process.
        self.capabilities = Capabilities(
            hardware_timed=s.rig_clock, process_bound=s.interface == "virtual"
        )
        self.codec = RigCanCodec(
            s.dbc_path(),
            [c.address or c.name for c in rig.channels],
            [a.drive_channel for a in rig.actuators],
        )
        self._feedback_by_id = {f.frame_id: (k, f) for k, f in enumerate(self.codec.feedback)}
        self._state_id = self.codec.state_msg.frame_id
        self._heartbeat_id = self.codec.rig_heartbeat_msg.frame_id
        self.bus: can.BusABC | None = None
        self._heartbeat_task: Any = None
        self._abort_reason = "controller_fault"
        #: Explanation of the non-OK bits of the last frame ("" when OK).
        self.status_reason = ""
        #: Link statistics since configure (counts of cycles and problems).
        self.link_stats: dict[str, int] = {}
        self._reset_link_state()

    # -- helpers -----------------------------------------------------------------------

    def _reset_link_state(self) -> None:
        n_fb = len(self.codec.feedback)
        self._pending = np.full(len(self.channels), np.nan)
        self._latest = np.full(len(self.channels), np.nan)
        self._fb_counter_seen = [-1] * n_fb
        self._fb_checks = [RollingCounter(f.name) for f in self.codec.feedback]
        self._state_check = RollingCounter(self.codec.state_msg.name)
        self._heartbeat_check = RollingCounter(self.codec.rig_heartbeat_msg.name)
        self._pending_bad = 0
        self._pending_invalid = 0
        self._flags = Status.OK
        self._reasons: list[str] = []
        self._echo = -1
        self._rig_status = Status.OK
        self._rig_state = -1
        self._rig_fault_code = 0
        self._sample_index = -1
        self._sample_wraps = 0
        self._have_set = False
        self._sp_counter = 0
        self._hb_counter = 0
        self._abort_counter = 0
        now = time.monotonic()
        self._last_heartbeat = -math.inf
        self._last_feedback = now
        self._reset_request = False
        self.link_stats = {
            "cycles": 0,
            "late_cycles": 0,
            "lost_frames": 0,
            "sequence_errors": 0,
            "error_frames": 0,
            "clamped_setpoints": 0,
        }
        sp = self.codec.setpoint_msg
        self._sp_msg = can.Message(
            arbitration_id=sp.frame_id, is_extended_id=False, data=bytearray(sp.length)
        )

    def _problem(self, bits: Status, reason: str) -> None:
        self._flags |= bits
        self._reasons.append(reason)

    def describe(self) -> dict[str, Any]:
        d = super().describe()
        s = self.can_settings
        d.update(
            interface=s.interface,
            channel=s.channel,
            bitrate=s.bitrate,
            dbc=str(s.dbc_path()),
            link=dict(self.link_stats),
        )
        return d

    # -- lifecycle ---------------------------------------------------------------------

    def _on_configure(self) -> None:
        self._reset_link_state()
        self.bus = open_bus(self.can_settings)
        try:
            self._start_heartbeat()
            self._await_rig(self.can_settings.connect_timeout_s)
        except BaseException:
            self._close_bus()
            raise

    def _start_heartbeat(self) -> None:
        hb = self.codec.controller_heartbeat_msg
        first = self.codec.encode_heartbeat(rig=False, state=1, counter=0)
        msg = can.Message(arbitration_id=hb.frame_id, is_extended_id=False, data=bytearray(first))

        def modify(m: can.Message) -> None:
            # Runs in python-can's cyclic-send thread before every heartbeat.
            self._hb_counter = (self._hb_counter + 1) & 0xFF
            code = CONTROLLER_STATE_CODES[self.state]
            m.data[:] = self.codec.encode_heartbeat(rig=False, state=code, counter=self._hb_counter)

        assert self.bus is not None
        self._heartbeat_task = self.bus.send_periodic(
            msg, self.can_settings.heartbeat_period_s, modifier_callback=modify
        )

    def _await_rig(self, timeout_s: float) -> None:
        """Read frames until a RigHeartbeat arrives (configure, reset)."""
        if timeout_s <= 0:
            return
        if self.bus is None:
            raise DriverStateError("can: cannot wait for the rig, the bus is not open")
        deadline = time.monotonic() + timeout_s
        seen = self._heartbeat_check.last
        while time.monotonic() < deadline:
            msg = self.bus.recv(timeout=min(0.01, max(deadline - time.monotonic(), 0.0)))
            if msg is not None:
                self._handle(msg)
            if self._heartbeat_check.last != seen or (seen >= 0 and self._heartbeat_fresh()):
                self._flags = Status.OK
                self._reasons.clear()
                return
        s = self.can_settings
        raise DriverError(
            f"can: no {self.codec.rig_heartbeat_msg.name} from the rig on interface "
            f"{s.interface!r} channel {s.channel!r} within {timeout_s:g} s (is the rig, or "
            f"`python -m drivers.can.emulator`, running on that bus?)"
        )

    def _heartbeat_fresh(self) -> bool:
        return time.monotonic() - self._last_heartbeat <= self.heartbeat_timeout_s

    def fault(self, reason: str) -> None:
        """Enter FAULT on the supervisor's request; the rig is sent an abort
        with reason ``supervisor_trip``."""
        self._abort_reason = "supervisor_trip"
        try:
            super().fault(reason)
        finally:
            self._abort_reason = "controller_fault"

    def _on_error(self, reason: str) -> None:
        # Tell the rig: it ramps home and latches its own fault.
        self.send_abort(self._abort_reason)

    def _on_reset(self) -> None:
        if self.bus is None:
            raise DriverStateError("can: cannot reset, the bus is not open")
        deadline = time.monotonic() + max(self.can_settings.connect_timeout_s, 5 * self.period_s)
        hold = np.array(self._latest_positions())
        self._reset_request = True
        try:
            while time.monotonic() < deadline:
                self._flags = Status.OK
                self._reasons.clear()
                self._cycle(hold, active=False)
                if (
                    self._heartbeat_fresh()
                    and self._rig_state not in (-1, RIG_STATE_FAULT)
                    and not (self._rig_status & Status.FAULT)
                ):
                    self._flags = Status.OK
                    self._reasons.clear()
                    self._last_feedback = time.monotonic()
                    return
        finally:
            self._reset_request = False
        why = (
            "no heartbeat from the rig"
            if not self._heartbeat_fresh()
            else f"the rig still reports fault {self.codec.fault_code_name(self._rig_fault_code)!r}"
        )
        raise DriverStateError(f"can: reset refused: {why}")

    def _latest_positions(self) -> list[float]:
        out = []
        for a in self.rig.actuators:
            i = [c.name for c in self.rig.channels].index(a.position_channel)
            v = self._latest[i]
            out.append(a.home_m if math.isnan(v) else float(v))
        return out

    def _close_bus(self) -> None:
        task, self._heartbeat_task = self._heartbeat_task, None
        if task is not None:
            # Stopping a dead task must not mask the close.
            with contextlib.suppress(Exception):
                task.stop()
        bus, self.bus = self.bus, None
        if bus is not None:
            # A last heartbeat saying UNCONFIGURED: the rig holds and stops
            # watching, instead of latching "controller heartbeat lost".
            with contextlib.suppress(Exception):
                hb = self.codec.controller_heartbeat_msg
                self._hb_counter = (self._hb_counter + 1) & 0xFF
                bus.send(
                    can.Message(
                        arbitration_id=hb.frame_id,
                        is_extended_id=False,
                        data=self.codec.encode_heartbeat(
                            rig=False, state=0, counter=self._hb_counter
                        ),
                    ),
                    timeout=self.can_settings.send_timeout_s,
                )
            bus.shutdown()

    def _on_cleanup(self) -> None:
        self._close_bus()

    def _on_close(self) -> None:
        self._close_bus()

    def send_abort(self, reason: str = "operator") -> bool:
        """Send a ``ControllerAbort`` frame (any thread; best effort).

        Parameters
        ----------
        reason : str
            A ``reason_code`` name of the DBC (``operator``, ``supervisor_trip``,
            ``remote``, ``controller_fault``); unknown names send ``unspecified``.

        Returns
        -------
        bool
            True when the frame went onto the bus.
        """
        bus = self.bus
        if bus is None:
            return False
        self._abort_counter = (self._abort_counter + 1) & 0xFF
        data = self.codec.encode_abort(self.codec.abort_reason_code(reason), self._abort_counter)
        try:
            bus.send(
                can.Message(
                    arbitration_id=self.codec.abort_msg.frame_id, is_extended_id=False, data=data
                ),
                timeout=self.can_settings.send_timeout_s,
            )
        except (can.CanError, OSError):
            return False
        return True

    # -- frame handling ----------------------------------------------------------------

    def _handle(self, msg: can.Message) -> None:
        if msg.is_error_frame:
            self.link_stats["error_frames"] += 1
            self._problem(Status.FAULT, f"CAN error frame on the bus (id 0x{msg.arbitration_id:X})")
            return
        fid = msg.arbitration_id
        fb = self._feedback_by_id.get(fid)
        if fb is not None:
            k, f = fb
            counter, bad, invalid = self.codec.decode_feedback(f, msg.data, self._pending)
            self._fb_counter_seen[k] = counter
            self._pending_bad |= bad << (8 * k)
            self._pending_invalid |= invalid << (8 * k)
            self._count(self._fb_checks[k], counter)
        elif fid == self._state_id:
            self._on_state(self.codec.decode_state(msg.data))
        elif fid == self._heartbeat_id:
            _state, counter = self.codec.decode_heartbeat(msg.data, rig=True)
            self._count(self._heartbeat_check, counter)
            self._last_heartbeat = time.monotonic()

    def _count(self, check: RollingCounter, counter: int) -> None:
        lost = check.check(counter)
        if lost:
            self.link_stats["sequence_errors"] += 1
            if lost > 0:
                self.link_stats["lost_frames"] += lost
                self._problem(
                    Status.SEQUENCE_ERROR,
                    f"{check.name}: {lost} frame(s) lost (counter jumped to {counter})",
                )
            else:
                self._problem(
                    Status.SEQUENCE_ERROR,
                    f"{check.name}: counter {counter} repeated or out of order",
                )

    def _on_state(self, st: dict[str, int]) -> None:
        counter = st["counter"]
        self._count(self._state_check, counter)
        missing = [
            f.name for k, f in enumerate(self.codec.feedback) if self._fb_counter_seen[k] != counter
        ]
        if missing:
            self._problem(
                Status.SEQUENCE_ERROR,
                f"rig cycle {counter}: incomplete feedback, missing {', '.join(missing)}",
            )
            # A reading of another cycle is not this cycle's: NaN, not a stale value.
            for k, f in enumerate(self.codec.feedback):
                if self._fb_counter_seen[k] != counter:
                    for idx, _sig in f.slots:
                        self._pending[idx] = np.nan
        if self._pending_bad:
            self._problem(
                Status.OUT_OF_RANGE,
                "measurement outside its DBC range: "
                + ", ".join(self._slot_names(self._pending_bad)),
            )
        if self._pending_invalid:
            self._problem(
                Status.SENSOR_FAULT,
                "rig sent no valid reading for "
                + ", ".join(self._slot_names(self._pending_invalid)),
            )
        self._pending_bad = self._pending_invalid = 0
        np.copyto(self._latest, self._pending)
        index = st["sample_index"]
        if 0 <= index < self._sample_index:
            self._sample_wraps += 1
        self._sample_index = index
        self._rig_status = Status(st["status"] & 0xFF)
        self._rig_state = st["rig_state"]
        self._rig_fault_code = st["fault_code"]
        self._echo = st["setpoint_counter"]
        self._have_set = True
        self._last_feedback = time.monotonic()

    def _slot_names(self, mask: int) -> list[str]:
        names = []
        for k, f in enumerate(self.codec.feedback):
            for j, (idx, _sig) in enumerate(f.slots):
                if mask >> (8 * k + j) & 1:
                    names.append(self.channels[idx].name)
        return names

    # -- real time ---------------------------------------------------------------------

    def _cycle(self, setpoints: np.ndarray, active: bool) -> bool:
        """Send one setpoint and wait for its answer; True when it came in time."""
        bus = self.bus
        if bus is None:
            self._problem(Status.FAULT, "bus not open")
            return False
        self._sp_counter = counter = (self._sp_counter + 1) & 0xFF
        data, clamped = self.codec.encode_setpoints(
            setpoints, counter, active=active, reset_request=self._reset_request
        )
        if clamped and active:
            self.link_stats["clamped_setpoints"] += 1
            names = [
                self.actuator_names[i] for i in range(len(self.actuator_names)) if clamped >> i & 1
            ]
            self._problem(
                Status.OUT_OF_RANGE,
                f"setpoint clamped to the DBC range (or not finite): {', '.join(names)}",
            )
        msg = self._sp_msg
        msg.data[:] = data
        try:
            bus.send(msg, timeout=self.can_settings.send_timeout_s)
        except (can.CanError, OSError) as exc:
            self._problem(Status.FAULT, f"CAN send failed: {exc}")
            return False
        deadline = time.monotonic() + self.rx_timeout_s
        while self._echo != counter:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            try:
                rx = bus.recv(timeout=remaining)
            except (can.CanError, OSError) as exc:
                self._problem(Status.FAULT, f"CAN receive failed: {exc}")
                return False
            if rx is None:
                return False
            self._handle(rx)
        return True

    def _exchange(self, setpoints: np.ndarray, frame: Frame, active: bool) -> Status:
        fresh = self._cycle(setpoints, active)
        stats = self.link_stats
        stats["cycles"] += 1
        if not fresh:
            stats["late_cycles"] += 1
        now = time.monotonic()
        if not self._heartbeat_fresh():
            self._problem(
                Status.COMM_LOST,
                f"no {self.codec.rig_heartbeat_msg.name} for "
                f"{now - self._last_heartbeat:.3f} s "
                f"(timeout {self.heartbeat_timeout_s:g} s)",
            )
        if now - self._last_feedback > self.heartbeat_timeout_s:
            self._problem(
                Status.COMM_LOST,
                f"no feedback from the rig for {now - self._last_feedback:.3f} s "
                f"(timeout {self.heartbeat_timeout_s:g} s)",
            )
        if self._rig_state == RIG_STATE_FAULT or self._rig_status & Status.FAULT:
            self._problem(
                Status.FAULT,
                f"rig reports fault {self.codec.fault_code_name(self._rig_fault_code)!r}",
            )
        np.copyto(frame.values, self._latest)
        if self._have_set:
            index = self._sample_index + (self._sample_wraps << self.codec.sample_index_bits)
            frame.timestamp = index * self.period_s
        status = self._flags | (self._rig_status & ~Status.FAULT)
        if status & ~Status.HELD:
            self.status_reason = "; ".join(self._reasons)
            if status & (Status.FAULT | Status.COMM_LOST):
                self._enter_fault(self.status_reason)
        else:
            self.status_reason = ""
        self._flags = Status.OK
        if self._reasons:
            self._reasons.clear()
        return status
