"""A rig-side CAN device: the simulated rig (:class:`drivers.sim.plant.SimulatedRig`)
behind the rig's DBC, so the CAN driver is tested end to end over a real
python-can bus.

Two clocks:

``lockstep``
    Each ``RigSetpoint`` frame advances the plant by one sample period and is
    answered at once (feedback frames, then ``RigState``). Deterministic: the
    plant sees exactly the driver's setpoints, one per cycle.
``paced``
    A thread advances the plant at the sample rate on absolute deadlines,
    applying the newest setpoint received (zero-order hold), like a rig
    controller with its own clock.

Either way the emulator sends ``RigHeartbeat`` every heartbeat period and
watches the controller's: silence beyond the timeout latches a fault and
ramps home, a gap in its counter sets SEQUENCE_ERROR, and a heartbeat with
state UNCONFIGURED means the controller is starting or leaving cleanly, so
the rig stops watching and holds. It checks setpoint counters (a gap sets
SEQUENCE_ERROR in the next status word), obeys ``ControllerAbort``
(velocity-limited ramp to home, fault latched until a ``reset_request``),
and goes silent while the plant reports COMM_LOST (an injected
``comm_loss`` fault).

Run from the command line::

    python -m drivers.can.emulator --interface virtual --channel rigctl
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import threading
import time
from collections.abc import Mapping
from typing import Any

import can
import numpy as np

from drivers.base import Status
from drivers.can.codec import RIG_STATE_ACTIVE, RIG_STATE_FAULT, RIG_STATE_HELD, RigCanCodec
from drivers.can.settings import CanSettings, open_bus, parse_can_settings
from rigctl.config import RigConfig, load_rig_config
from rigctl.errors import ConfigError, DriverError, RigctlError

__all__ = ["EMULATOR_MODES", "CanRigEmulator", "main"]

EMULATOR_MODES = ("lockstep", "paced")


class CanRigEmulator:
    """The simulated rig as a CAN device.

    Parameters
    ----------
    rig : RigConfig
        The rig (channels, actuators, vehicle, sample rate).
    settings : CanSettings or mapping, optional
        Bus and DBC settings (default ``rig.driver.settings`` when the rig's
        driver is ``can``, else the defaults); ``settings.emulator`` are the
        plant's settings.
    bus : can.BusABC, optional
        An open bus to use (not shut down by :meth:`close`); default: open
        one from the settings.
    plant : object, optional
        A plant with the :class:`~drivers.sim.plant.SimulatedRig` interface;
        default a new SimulatedRig.
    mode : {"lockstep", "paced"}
        Clock of the rig (see the module docstring).
    """

    def __init__(
        self,
        rig: RigConfig,
        settings: CanSettings | Mapping[str, Any] | None = None,
        *,
        bus: can.BusABC | None = None,
        plant: Any = None,
        mode: str = "lockstep",
    ) -> None:
        if mode not in EMULATOR_MODES:
            raise ConfigError(f"emulator mode must be one of {EMULATOR_MODES}, got {mode!r}")
        if settings is None:
            settings = rig.driver.settings if rig.driver.name == "can" else {}
        self.settings = (
            settings if isinstance(settings, CanSettings) else parse_can_settings(dict(settings))
        )
        self.rig = rig
        self.mode = mode
        self.period_s = 1.0 / rig.sample_rate_hz
        self.heartbeat_timeout_s = (
            self.settings.heartbeat_timeout_s or rig.safety.heartbeat_timeout_s
        )
        self.codec = RigCanCodec(
            self.settings.dbc_path(),
            [c.address or c.name for c in rig.channels],
            [a.drive_channel for a in rig.actuators],
        )
        if plant is None:
            from drivers.sim.plant import SimulatedRig

            plant = SimulatedRig(rig, dict(self.settings.emulator))
        self.plant = plant
        self._own_bus = bus is None
        self.bus = open_bus(self.settings) if bus is None else bus
        n_act = len(rig.actuators)
        self._setpoints = np.array([a.home_m for a in rig.actuators], dtype=float)
        self._received = np.zeros(n_act)
        self._values = np.full(len(rig.channels), np.nan)
        names = [c.name for c in rig.channels]
        self._position_index = [names.index(a.position_channel) for a in rig.actuators]
        self._home = np.array([a.home_m for a in rig.actuators])
        self._ramp_step_m = np.array(
            [
                rig.safety.ramp_velocity_fraction * a.velocity_m_s * self.period_s
                for a in rig.actuators
            ]
        )
        self._lock = threading.RLock()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._closed = False
        self._drop: dict[int, int] = {}
        self._overrides: dict[int, float] = {}
        #: Counts of what the emulator saw and did.
        self.stats = {
            "steps": 0,
            "setpoints": 0,
            "setpoint_gaps": 0,
            "heartbeat_gaps": 0,
            "aborts": 0,
            "silent_steps": 0,
        }
        self.reset()

    # -- state -----------------------------------------------------------------------

    def reset(self) -> None:
        """Back to rest: plant reset, no latched fault, counters cleared."""
        with self._lock:
            self.plant.reset()
            self._active = False
            self._fault_code = 0
            self._ramping = False
            self._sp_counter_last = -1
            self._ctrl_hb_counter = -1
            self._sp_applied = 0
            self._sequence_flag = False
            self._step_index = 0
            self._tx_counter = 0
            self._hb_counter = 0
            self._last_ctrl_heartbeat = -1.0
            self._next_heartbeat = 0.0
            self._silent = False
            self._setpoints[:] = self._home

    @property
    def fault_name(self) -> str:
        """Name of the latched rig fault ("none" when healthy)."""
        return self.codec.fault_code_name(self._fault_code)

    @property
    def received_setpoints(self) -> np.ndarray:
        """Copy of the last decoded setpoints (m), as the rig received them."""
        with self._lock:
            return self._received.copy()

    @property
    def time_s(self) -> float:
        return float(self.plant.time_s)

    def inject_fault(
        self, kind: str, channel: str | None = None, at_s: float | None = None, **params: Any
    ) -> None:
        """Inject a plant fault (see SimulatedRig.inject_fault), thread-safe."""
        with self._lock:
            self.plant.inject_fault(kind, channel=channel, at_s=at_s, **params)

    def drop_frames(self, message: str, count: int = 1) -> None:
        """Do not send the next ``count`` frames of ``message`` (a lost-frame test)."""
        frame_id = self.codec.db.get_message_by_name(message).frame_id
        with self._lock:
            self._drop[frame_id] = self._drop.get(frame_id, 0) + count

    def override_channel(self, channel: str, value: float | None) -> None:
        """Send ``value`` instead of the plant's reading of ``channel`` (None: stop)."""
        idx = [c.name for c in self.rig.channels].index(channel)
        with self._lock:
            if value is None:
                self._overrides.pop(idx, None)
            else:
                self._overrides[idx] = float(value)

    def send_error_frame(self) -> None:
        """Put an error frame on the bus (as a disturbed bus would)."""
        self.bus.send(
            can.Message(is_error_frame=True, arbitration_id=0x4, dlc=8, is_extended_id=False)
        )

    # -- frames ----------------------------------------------------------------------

    def _send(self, frame_id: int, data: bytes) -> None:
        pending = self._drop.get(frame_id)
        if pending:
            self._drop[frame_id] = pending - 1
            return
        # A full transmit queue loses the frame, as on a real bus.
        with contextlib.suppress(can.CanError):
            self.bus.send(
                can.Message(arbitration_id=frame_id, is_extended_id=False, data=data),
                timeout=self.settings.send_timeout_s,
            )

    def handle(self, msg: can.Message) -> bool:
        """Process one received frame; True when it was a setpoint."""
        if msg.is_error_frame or self._silent:
            return False
        fid = msg.arbitration_id
        codec = self.codec
        if fid == codec.setpoint_msg.frame_id:
            counter, active, reset_request = codec.decode_setpoints(msg.data, self._received)
            self.stats["setpoints"] += 1
            last = self._sp_counter_last
            if last >= 0 and (counter - last) & 0xFF != 1:
                self._sequence_flag = True
                self.stats["setpoint_gaps"] += 1
            self._sp_counter_last = counter
            self._sp_applied = counter
            if reset_request and self._fault_code and self._controller_alive():
                self._fault_code = 0
                self._ramping = False
            self._active = active
            if active and not self._fault_code:
                self._setpoints[:] = self._received
            return True
        if fid == codec.controller_heartbeat_msg.frame_id:
            state, counter = codec.decode_heartbeat(msg.data, rig=False)
            last, self._ctrl_hb_counter = self._ctrl_hb_counter, counter
            if last >= 0 and (counter - last) & 0xFF != 1:
                self._sequence_flag = True
                self.stats["heartbeat_gaps"] += 1
            if state == 0:
                # An UNCONFIGURED controller is starting or leaving: not in
                # control, so its silence is no loss and its counters start afresh.
                self._last_ctrl_heartbeat = -1.0
                self._sp_counter_last = -1
                self._ctrl_hb_counter = -1
                self._active = False
            else:
                self._last_ctrl_heartbeat = time.monotonic()
        elif fid == codec.abort_msg.frame_id:
            self.stats["aborts"] += 1
            self._latch("abort")
        return False

    def _controller_alive(self) -> bool:
        return (
            self._last_ctrl_heartbeat >= 0
            and time.monotonic() - self._last_ctrl_heartbeat <= self.heartbeat_timeout_s
        )

    def _latch(self, name: str) -> None:
        if not self._fault_code:
            self._fault_code = self.codec.fault_code(name)
            self._ramping = True
            # Start the ramp from where the actuators are, not from the last command.
            pos = self._values[self._position_index]
            self._setpoints[:] = np.where(np.isfinite(pos), pos, self._setpoints)

    def _heartbeat(self, now: float) -> None:
        if now >= self._next_heartbeat:
            self._next_heartbeat = now + self.settings.heartbeat_period_s
            if not self._silent:
                self._hb_counter = (self._hb_counter + 1) & 0xFF
                state = (
                    RIG_STATE_FAULT
                    if self._fault_code
                    else RIG_STATE_ACTIVE
                    if self._active
                    else RIG_STATE_HELD
                )
                self._send(
                    self.codec.rig_heartbeat_msg.frame_id,
                    self.codec.encode_heartbeat(rig=True, state=state, counter=self._hb_counter),
                )
        if self._last_ctrl_heartbeat >= 0 and not self._controller_alive():
            self._latch("controller_heartbeat_lost")

    def step(self) -> Status:
        """Advance the plant one sample period and send the cycle's frames."""
        with self._lock:
            self._heartbeat(time.monotonic())
            if self._ramping:
                delta = np.clip(self._home - self._setpoints, -self._ramp_step_m, self._ramp_step_m)
                self._setpoints += delta
                if np.allclose(self._setpoints, self._home, atol=1e-12, rtol=0):
                    self._ramping = False
            # A latched fault keeps the servo loop closed on the ramp, then on home.
            moving = bool(self._fault_code) or self._active
            self.plant.step(self._setpoints, moving)
            status = Status(int(self.plant.measure(self._values)))
            for idx, value in self._overrides.items():
                self._values[idx] = value
            # The reading is the state at the start of the step (time index/rate).
            index = self._step_index
            self._step_index += 1
            self.stats["steps"] += 1
            # A plant comm_loss fault silences the rig's transmitter and receiver.
            self._silent = bool(status & Status.COMM_LOST)
            if self._silent:
                self.stats["silent_steps"] += 1
                return status
            if self._sequence_flag:
                status |= Status.SEQUENCE_ERROR
                self._sequence_flag = False
            if self._fault_code:
                status |= Status.FAULT
            if not self._active or self._fault_code:
                status |= Status.HELD
            rig_state = (
                RIG_STATE_FAULT
                if self._fault_code
                else RIG_STATE_ACTIVE
                if self._active
                else RIG_STATE_HELD
            )
            self._tx_counter = counter = (self._tx_counter + 1) & 0xFF
            for frame_id, data in self.codec.encode_feedback(self._values, counter):
                self._send(frame_id, data)
            self._send(
                self.codec.state_msg.frame_id,
                self.codec.encode_state(
                    rig_state=rig_state,
                    status=int(status),
                    fault_code=self._fault_code,
                    sample_index=index,
                    setpoint_counter=self._sp_applied,
                    counter=counter,
                ),
            )
            return status

    # -- threads ---------------------------------------------------------------------

    def _run_lockstep(self) -> None:
        hb_period = self.settings.heartbeat_period_s
        while not self._stop.is_set():
            msg = self.bus.recv(timeout=hb_period / 2)
            with self._lock:
                if msg is None:
                    self._heartbeat(time.monotonic())
                elif self.handle(msg) or (
                    self._silent and msg.arbitration_id == self.codec.setpoint_msg.frame_id
                ):
                    # While silent the plant still runs (held) on the controller's cycle.
                    self.step()
                else:
                    self._heartbeat(time.monotonic())

    def _run_paced(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            next_t += self.period_s
            while True:
                msg = self.bus.recv(timeout=0.0)
                if msg is None:
                    break
                with self._lock:
                    self.handle(msg)
            with self._lock:
                if (
                    self._active
                    and not self._fault_code
                    and self._last_ctrl_heartbeat >= 0
                    and not self._controller_alive()
                ):
                    self._latch("controller_heartbeat_lost")
                self.step()
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            elif delay < -10 * self.period_s:
                next_t = time.monotonic()  # skip ahead after a stall, never burst

    def start(self) -> CanRigEmulator:
        """Run the rig in a background thread (the mode's clock)."""
        if self._thread is not None:
            raise DriverError("emulator already running")
        self._stop.clear()
        target = self._run_lockstep if self.mode == "lockstep" else self._run_paced
        self._thread = threading.Thread(target=target, name=f"can-rig-{self.mode}", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the background thread (the bus stays open)."""
        thread, self._thread = self._thread, None
        if thread is not None:
            self._stop.set()
            thread.join(timeout=5.0)

    def close(self) -> None:
        """Stop and release the bus if the emulator opened it. Safe twice."""
        if self._closed:
            return
        self._closed = True
        self.stop()
        if self._own_bus:
            self.bus.shutdown()

    def __enter__(self) -> CanRigEmulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def main(argv: list[str] | None = None) -> int:
    """Command line: run the emulator until interrupted or ``--duration`` ends."""
    ap = argparse.ArgumentParser(
        prog="python -m drivers.can.emulator",
        description="Simulated rig as a CAN device (rig DBC).",
    )
    ap.add_argument("--config", help="rig TOML file (default: the built-in simulated rig)")
    ap.add_argument("--interface", help="python-can interface (default from the settings)")
    ap.add_argument("--channel", help="bus channel (default from the settings)")
    ap.add_argument("--bitrate", type=int, help="bit rate (bit/s)")
    ap.add_argument("--port", type=int, help="udp_multicast port")
    ap.add_argument("--mode", choices=EMULATOR_MODES, default="lockstep")
    ap.add_argument("--duration", type=float, default=None, help="run this long (s)")
    args = ap.parse_args(argv)
    try:
        rig = load_rig_config(args.config)
        settings = dict(rig.driver.settings) if rig.driver.name == "can" else {}
        for key in ("interface", "channel", "bitrate"):
            if getattr(args, key) is not None:
                settings[key] = getattr(args, key)
        if args.port is not None:
            settings.setdefault("bus_options", {})["port"] = args.port
        with CanRigEmulator(rig, settings, mode=args.mode).start() as emu:
            print(
                f"emulator: {args.mode} on {emu.settings.interface} {emu.settings.channel}",
                flush=True,
            )
            end = None if args.duration is None else time.monotonic() + args.duration
            try:
                while end is None or time.monotonic() < end:
                    time.sleep(0.05)
            except KeyboardInterrupt:
                pass
            print(f"emulator: stopped after {emu.stats['steps']} steps", flush=True)
    except RigctlError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
