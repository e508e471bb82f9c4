"""A small test-double driver for the loop and supervisor tests.

Each actuator follows its setpoint through a first-order lag (time constant
``tau_s``) when the driver is ACTIVE and holds otherwise; the LVDTs, load
cells and accelerometers are simple functions of the actuator motion plus
seeded noise (so healthy readings never repeat). Faults are injected with
:meth:`LagRig.inject` at a given rig time, by kind:

``nan``        the channel reads NaN
``stuck``      the channel repeats its last value
``range``      the channel reads ``value`` (e.g. outside its range)
``stall``      the actuator stops moving (no status bit)
``runaway``    the actuator moves at ``value`` m/s away from its setpoint
``status``     the frame carries the status bits ``value``
``silence``    the frame timestamp stops advancing (heartbeat loss)
``force``      the load cell reads static + ``value`` N
``refuse``     the driver goes to FAULT (holds; setpoints ignored)
``interlock``  the driver drops to INACTIVE by itself (frames marked HELD)
"""

from __future__ import annotations

import numpy as np

from drivers.base import Capabilities, Frame, RigDriver, State, Status


class LagRig(RigDriver):
    driver_name = "lagrig"
    # It advances one period per exchange and nothing else moves it: a simulation.
    capabilities = Capabilities(virtual_time=True)

    def __init__(self, rig, settings=None, *, tau_s=0.002, start_position=None, noise=1e-6, seed=0):
        super().__init__(rig, settings or {})
        self.tau_s = tau_s
        self.noise = noise
        self.rng = np.random.default_rng(seed)
        n_act = len(rig.actuators)
        self.pos = np.zeros(n_act) if start_position is None else np.array(start_position, float)
        self.vel = np.zeros(n_act)
        names = [c.name for c in self.channels]
        self.pos_idx = [names.index(a.position_channel) for a in rig.actuators]
        self.force_idx = [names.index(a.force_channel) for a in rig.actuators]
        self.lvdt_idx = [i for i, c in enumerate(self.channels) if c.kind == "lvdt"]
        self.accel_idx = [i for i, c in enumerate(self.channels) if c.kind == "accel"]
        self.static_n = 60e3
        self.n = 0
        self.faults: list[dict] = []
        self.activations = 0
        self.configured = 0
        self.sent: list[np.ndarray] = []  # every setpoint received while ACTIVE
        self._frozen: dict[int, float] = {}
        self._ts = 0.0

    def inject(self, kind, at_s, channel=None, value=None):
        self.faults.append({"kind": kind, "at_s": at_s, "channel": channel, "value": value})

    def _on_configure(self):
        self.configured += 1

    def _on_activate(self):
        self.activations += 1

    def _active_faults(self, t):
        return [f for f in self.faults if t >= f["at_s"]]

    def _exchange(self, setpoints, frame: Frame, active: bool) -> Status:
        dt = self.period_s
        t = self.n * dt
        self.n += 1
        faults = self._active_faults(t)
        kinds = {f["kind"]: f for f in faults}
        if "refuse" in kinds and self.state.name != "FAULT":
            self._enter_fault("refused")
        if "interlock" in kinds and self.state is State.ACTIVE:
            self.state = State.INACTIVE  # a hardware interlock drops out of ACTIVE
        active = active and self.state.name == "ACTIVE"
        if active:
            self.sent.append(np.array(setpoints, float))
            old = self.pos.copy()
            a = dt / (self.tau_s + dt)
            new = self.pos + a * (np.asarray(setpoints) - self.pos)
            if "stall" in kinds:
                new = self.pos.copy()
            if "runaway" in kinds:
                new = self.pos + kinds["runaway"]["value"] * dt
            self.vel = (new - old) / dt
            self.pos = new
        v = frame.values
        v[:] = 0.0
        v[self.pos_idx] = self.pos
        v[self.force_idx] = self.static_n + 1e6 * self.pos
        v[self.lvdt_idx] = 0.3 * self.pos.mean()
        v[self.accel_idx] = self.vel.mean()
        v += self.noise * self.rng.standard_normal(v.size)
        status = Status.OK
        for f in faults:
            ch = f["channel"]
            idx = None if ch is None else self.channel_index(ch)
            if f["kind"] == "nan":
                v[idx] = np.nan
            elif f["kind"] == "stuck":
                self._frozen.setdefault(idx, float(v[idx]))
                v[idx] = self._frozen[idx]
            elif f["kind"] == "range":
                v[idx] = f["value"]
            elif f["kind"] == "force":
                v[idx] = self.static_n + f["value"]
            elif f["kind"] == "status":
                status |= Status(f["value"])
        if "silence" not in kinds:
            self._ts = t
        frame.timestamp = self._ts
        return status
