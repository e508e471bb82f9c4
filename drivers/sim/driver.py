"""The simulated rig behind the driver interface: :class:`SimDriver`,
registered as ``"sim"`` in :data:`drivers.base.BUILTIN_DRIVERS`.

It runs on virtual time: an exchange advances the plant by one sample
period and returns at once, so a loop on the virtual clock runs as fast as
the machine allows, and a loop on the real-time clock paces it; the frame's
timestamp is always the plant's time. It declares the capabilities a
simulation has (:class:`~drivers.base.Capabilities`): virtual time,
speculative blocks it can rewind, and its whole state (the plant: state
vector, delay lines, noise generator, faults) as bytes for iteration sessions.
"""

from __future__ import annotations

import pickle
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from drivers.base import Capabilities, Frame, RigDriver, State, Status
from drivers.sim.faults import Fault
from drivers.sim.plant import SimulatedRig
from drivers.sim.settings import parse_settings
from rigctl.config import RigConfig
from rigctl.errors import DriverError, DriverStateError

__all__ = ["SimDriver"]

#: Faults whose status bit makes a reset pointless while they last.
_LATCHING = {"comm_loss": "COMM_LOST", "pressure_drop": "PRESSURE_LOW", "dropout": "SENSOR_FAULT"}


class SimDriver(RigDriver):
    """Driver of the simulated rig.

    Parameters
    ----------
    rig : RigConfig
        The rig (two posts, middle then rear axle).
    settings : mapping, optional
        Sim settings (see :class:`drivers.sim.settings.SimSettings`); default
        ``rig.driver.settings``. Validated here, so a typo fails at once.

    Raises
    ------
    ConfigError
        Invalid settings, or a rig the simulation cannot represent (raised
        here, before any lifecycle transition, so the CLI reports bad input).
    """

    driver_name: ClassVar[str] = "sim"
    capabilities = Capabilities(virtual_time=True, rewind=True, state_snapshot=True)

    def __init__(self, rig: RigConfig, settings: Mapping[str, Any] | None = None) -> None:
        super().__init__(rig, settings)
        self.sim_settings = parse_settings(self.settings)
        self.plant: SimulatedRig | None = None
        # Building the model is pure computation (no I/O), so do it now to
        # validate everything; configure() then uses this plant.
        self._spare: SimulatedRig | None = SimulatedRig(rig, self.sim_settings)
        cls = type(self)
        self._plain_exchange = (
            cls._exchange is SimDriver._exchange and cls.exchange is RigDriver.exchange
        )

    # -- lifecycle hooks --------------------------------------------------------------

    def _on_configure(self) -> None:
        """Build the plant at its static equilibrium (the trailer at rest on the posts)."""
        plant, self._spare = self._spare, None
        if plant is None:
            plant = SimulatedRig(self.rig, self.sim_settings)
        self.plant = plant

    def _on_cleanup(self) -> None:
        self.plant = None

    def _on_close(self) -> None:
        self.plant = None

    def _on_reset(self) -> None:
        plant = self._require_plant()
        step = round(plant.time_s * plant.sample_rate)
        still = sorted(
            {
                _LATCHING[f.kind]
                for f in plant.faults.faults
                if f.kind in _LATCHING and f.active(step)
            }
        )
        if still:
            raise DriverStateError(
                f"sim: cannot reset while the rig still reports {', '.join(still)}; "
                f"clear the faults first"
            )

    # -- faults -----------------------------------------------------------------------

    def _require_plant(self) -> SimulatedRig:
        if self.plant is None:
            raise DriverStateError(f"{self.driver_name}: not configured (state {self.state.name})")
        return self.plant

    def inject_fault(
        self, kind: str, channel: str | None = None, at_s: float | None = None, **params: Any
    ) -> Fault:
        """Inject a fault into the plant (see :mod:`drivers.sim.faults`).

        Raises
        ------
        DriverStateError
            When the driver is not configured.
        ConfigError
            An unknown kind, channel or parameter.
        """
        return self._require_plant().inject_fault(kind, channel, at_s, **params)

    def clear_faults(self) -> None:
        """Remove every injected fault."""
        self._require_plant().clear_faults()

    # -- real time --------------------------------------------------------------------

    def _exchange(self, setpoints: np.ndarray, frame: Frame, active: bool) -> Status:
        """One cycle: read the sensors, apply ``setpoints`` for one period (real-time path)."""
        plant = self.plant
        if plant is None:  # pragma: no cover - the base class refuses UNCONFIGURED
            raise DriverError("sim: no plant")
        status, frame.timestamp = plant.exchange_one(setpoints, active, frame.values)
        return status

    def exchange_block(
        self, setpoints: np.ndarray, values: np.ndarray, timestamps: np.ndarray
    ) -> Status:
        """Exchange ``n`` cycles in one call; the same readings as ``n`` calls of
        :meth:`exchange` (bit for bit), much faster. Never raises for a plant
        failure: the driver goes to FAULT."""
        frame = self.frame
        if self.state is State.UNCONFIGURED:
            values[:] = np.nan
            frame.values[:] = np.nan
            frame.status = Status.FAULT
            return Status.FAULT
        try:
            status = self._exchange_block(setpoints, values, timestamps, self.state is State.ACTIVE)
        except Exception as exc:
            self._enter_fault(f"exchange failed: {type(exc).__name__}: {exc}")
            frame.status = Status.FAULT
            return Status.FAULT
        if self.state is State.FAULT:
            status |= Status.FAULT
        elif self.state is not State.ACTIVE:
            status |= Status.HELD
        if values.shape[0]:
            frame.values[:] = values[-1]
            frame.timestamp = float(timestamps[-1])
        frame.status = status
        return status

    def exchange_block_speculative(
        self,
        setpoints: np.ndarray,
        values: np.ndarray,
        timestamps: np.ndarray,
        statuses: np.ndarray,
    ) -> tuple | None:
        """Exchange ``n`` cycles that :meth:`rewind` can take back (virtual time).

        The drive loop in virtual time runs a block ahead, lets the supervisor
        judge it, and rewinds when a cycle of it needs the per-cycle path (a
        trip, an abort): a simulation can undo what a real rig cannot.
        Parameters as :meth:`drivers.base.RigDriver.exchange_block_speculative`.

        Returns
        -------
        tuple or None
            The snapshot to :meth:`rewind` to; None when nothing was exchanged
            (the driver is not ACTIVE, or the plant refused: the caller takes
            the per-cycle path, which reports it the usual way), and always
            for a subclass that overrides the per-cycle exchange (a block
            would bypass what it does).
        """
        plant = self.plant
        if plant is None or self.state is not State.ACTIVE or not self._plain_exchange:
            return None
        snap = plant.snapshot()
        try:
            status = plant.run_block(setpoints, True, values, timestamps)
        except Exception:
            plant.restore(snap)
            return None
        statuses[:] = plant.last_status
        frame = self.frame
        frame.values[:] = values[-1]
        frame.timestamp = float(timestamps[-1])
        frame.status = status
        return snap

    def rewind(self, snapshot: object) -> None:
        """Undo the cycles since :meth:`exchange_block_speculative` returned ``snapshot``."""
        if not isinstance(snapshot, tuple):
            raise TypeError(f"sim: rewind needs a snapshot of this driver, got {type(snapshot)}")
        self._require_plant().restore(snapshot)

    # -- state for iteration sessions -------------------------------------------------

    def snapshot_state(self) -> bytes:
        """The plant (state vector, delay lines, noise generator, faults) as a pickle.

        Raises
        ------
        DriverStateError
            When the driver is not configured.
        """
        return pickle.dumps(self._require_plant(), protocol=pickle.HIGHEST_PROTOCOL)

    def restore_state(self, state: bytes) -> None:
        """Replace the plant by one from :meth:`snapshot_state` (driver configured).

        The state is a pickle: load only states you saved yourself.

        Raises
        ------
        DriverStateError
            When the driver is not configured.
        DriverError
            When ``state`` is not a saved plant of a rig with these channels.
        """
        self._require_plant()
        try:
            plant = pickle.loads(state)
        except Exception as exc:
            raise DriverError(
                f"{self.driver_name}: cannot read the saved rig state: {exc}"
            ) from exc
        if not isinstance(plant, SimulatedRig):
            raise DriverError(
                f"{self.driver_name}: the saved rig state holds a {type(plant).__name__}, "
                f"not a simulated rig"
            )
        saved = [c.name for c in plant.rig.channels]
        if saved != [c.name for c in self.rig.channels]:
            raise DriverError(
                f"{self.driver_name}: the saved rig state has channels {saved}, this rig "
                f"{[c.name for c in self.rig.channels]}"
            )
        self.plant = plant

    def _exchange_block(
        self, setpoints: np.ndarray, values: np.ndarray, timestamps: np.ndarray, active: bool
    ) -> Status:
        """Backend hook of :meth:`exchange_block`."""
        plant = self._require_plant()
        sp = np.asarray(setpoints, dtype=float)
        n = sp.shape[0]
        if sp.shape != (n, len(self.actuator_names)) or values.shape != (n, len(self.channels)):
            raise DriverError(
                f"sim: exchange_block needs setpoints ({n}, {len(self.actuator_names)}) and "
                f"values ({n}, {len(self.channels)}), got {sp.shape} and {values.shape}"
            )
        return plant.run_block(sp, active, values, timestamps)
