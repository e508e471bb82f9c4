"""The driver base class: lifecycle, the real-time exchange template, the registry."""

from __future__ import annotations

import sys
import textwrap

import numpy as np
import pytest

from drivers.base import (
    BUILTIN_DRIVERS,
    Capabilities,
    RigDriver,
    State,
    Status,
    create_driver,
    load_driver_class,
)
from rigctl.errors import (
    CapabilityError,
    DriverDependencyError,
    DriverError,
    DriverNotFoundError,
    DriverStateError,
)


class EchoDriver(RigDriver):
    """Test double: actuator positions follow the setpoints when ACTIVE."""

    driver_name = "echo"

    def __init__(self, rig, settings=None):
        super().__init__(rig, settings)
        self.calls: list[str] = []
        self.position = np.zeros(len(self.actuator_names))
        self.explode = False
        self.t = 0.0

    def _on_configure(self):
        self.calls.append("configure")

    def _on_activate(self):
        self.calls.append("activate")

    def _on_deactivate(self):
        self.calls.append("deactivate")

    def _on_cleanup(self):
        self.calls.append("cleanup")

    def _on_error(self, reason):
        self.calls.append(f"error:{reason}")

    def _on_close(self):
        self.calls.append("close")

    def _exchange(self, setpoints, frame, active):
        if self.explode:
            raise OSError("bus off")
        if active:
            self.position[:] = setpoints
        frame.values[:] = 0.0
        for i, a in enumerate(self.rig.actuators):
            frame.values[self.channel_index(a.position_channel)] = self.position[i]
        self.t += self.period_s
        frame.timestamp = self.t
        return Status.OK


def test_lifecycle_order_and_hooks(rig_config):
    d = EchoDriver(rig_config)
    assert d.state is State.UNCONFIGURED
    d.configure()
    assert d.state is State.INACTIVE
    d.activate()
    assert d.state is State.ACTIVE
    d.deactivate()
    d.cleanup()
    assert d.state is State.UNCONFIGURED
    assert d.calls == ["configure", "activate", "deactivate", "cleanup"]
    d.close()
    d.close()  # safe twice
    assert d.calls.count("close") == 1


@pytest.mark.parametrize(
    ("prepare", "action"),
    [
        ([], "activate"),
        ([], "deactivate"),
        (["configure"], "configure"),
        (["configure", "activate"], "cleanup"),
        ([], "reset"),
    ],
)
def test_illegal_transitions_raise(rig_config, prepare, action):
    d = EchoDriver(rig_config)
    for step in prepare:
        getattr(d, step)()
    with pytest.raises(DriverStateError, match="cannot go to"):
        getattr(d, action)()
    d.close()


def test_setpoints_honoured_only_when_active(rig_config):
    with EchoDriver(rig_config) as d:
        d.configure()
        idx = d.channel_index("middle_actuator")
        frame = d.exchange(np.array([0.01, 0.02]))
        assert frame.values[idx] == 0.0
        assert frame.status == Status.HELD
        assert not frame.status.is_fault
        d.activate()
        frame = d.exchange(np.array([0.01, 0.02]))
        assert frame.values[idx] == pytest.approx(0.01)
        assert frame.status == Status.OK
    assert d.state is State.UNCONFIGURED
    assert "deactivate" in d.calls and "cleanup" in d.calls


def test_backend_exception_becomes_fault_status_not_raise(rig_config):
    with EchoDriver(rig_config) as d:
        d.configure()
        d.activate()
        d.explode = True
        frame = d.exchange(np.zeros(2))
        assert frame.status & Status.FAULT
        assert frame.status.is_fault
        assert d.state is State.FAULT
        assert "bus off" in d.fault_reason
        assert any(c.startswith("error:") for c in d.calls)
        # from FAULT only reset() leads back
        d.explode = False
        d.reset()
        assert d.state is State.INACTIVE
        assert d.fault_reason == ""


def test_exchange_on_unconfigured_reports_fault(rig_config):
    d = EchoDriver(rig_config)
    frame = d.exchange(np.zeros(2))
    assert frame.status & Status.FAULT
    assert np.isnan(frame.values).all()


def test_exchange_block_matches_cycle_by_cycle(rig_config):
    a, b = EchoDriver(rig_config), EchoDriver(rig_config)
    for d in (a, b):
        d.configure()
        d.activate()
    sp = np.column_stack([np.linspace(0, 0.01, 50), np.linspace(0, -0.01, 50)])
    values = np.empty((50, len(a.channels)))
    stamps = np.empty(50)
    status = a.exchange_block(sp, values, stamps)
    assert status == Status.OK
    for i in range(50):
        f = b.exchange(sp[i])
        np.testing.assert_array_equal(values[i], f.values)
        assert stamps[i] == f.timestamp
    a.close()
    b.close()


def test_status_describe():
    s = Status.COMM_LOST | Status.SEQUENCE_ERROR
    assert s.describe() == "COMM_LOST|SEQUENCE_ERROR"
    assert Status.OK.describe() == "OK"
    assert not Status.HELD.is_fault
    assert (Status.HELD | Status.PRESSURE_LOW).is_fault


def test_registry_names_builtin_drivers():
    assert set(BUILTIN_DRIVERS) == {"sim", "can", "analog"}


def test_unknown_driver_lists_known_names():
    with pytest.raises(DriverNotFoundError, match=r"no driver named 'warp'.*sim"):
        load_driver_class("warp")


def test_import_path_driver(rig_config, tmp_path, monkeypatch):
    (tmp_path / "thirdparty_rig.py").write_text(
        textwrap.dedent(
            """
            from drivers.base import RigDriver, Status
            class Rig(RigDriver):
                driver_name = "thirdparty"
                def _exchange(self, setpoints, frame, active):
                    frame.values[:] = 1.0
                    return Status.OK
            NotADriver = object
            """
        )
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    cls = load_driver_class("thirdparty_rig:Rig")
    rig = rig_config.model_copy(
        update={"driver": rig_config.driver.model_copy(update={"name": "thirdparty_rig:Rig"})}
    )
    with create_driver(rig) as d:
        assert isinstance(d, cls)
        d.configure()
        assert (d.exchange(np.zeros(2)).values == 1.0).all()
    with pytest.raises(DriverNotFoundError, match="not a RigDriver subclass"):
        load_driver_class("thirdparty_rig:NotADriver")
    with pytest.raises(DriverNotFoundError, match="has no attribute 'Nope'"):
        load_driver_class("thirdparty_rig:Nope")
    with pytest.raises(DriverNotFoundError, match="must look like"):
        load_driver_class("thirdparty_rig:")
    with pytest.raises(DriverNotFoundError, match="module 'no_such_module_xyz' not found"):
        load_driver_class("no_such_module_xyz:Rig")


def test_missing_optional_dependency_names_driver_module_and_cause(tmp_path, monkeypatch):
    (tmp_path / "needs_dep_rig.py").write_text("import surely_not_installed_pkg\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "needs_dep_rig", raising=False)
    with pytest.raises(DriverDependencyError) as info:
        load_driver_class("needs_dep_rig:Rig")
    msg = str(info.value)
    assert "needs_dep_rig" in msg and "surely_not_installed_pkg" in msg
    assert isinstance(info.value, ImportError) and isinstance(info.value, DriverError)


def test_hook_failure_during_configure_is_a_driver_error(rig_config):
    class Broken(EchoDriver):
        def _on_configure(self):
            raise OSError("no such device")

    d = Broken(rig_config)
    with pytest.raises(DriverError, match="no such device"):
        d.configure()
    assert d.state is State.FAULT
    d.close()


# ---------------------------------------------------------------- capabilities


def test_capabilities_default_to_none_and_are_described(rig_config):
    assert RigDriver.capabilities == Capabilities()
    assert Capabilities().declared() == ()
    d = EchoDriver(rig_config)
    assert d.capabilities.to_dict() == {
        "virtual_time": False,
        "rewind": False,
        "hardware_timed": False,
        "state_snapshot": False,
        "process_bound": False,
    }
    assert d.describe()["capabilities"] == d.capabilities.to_dict()
    assert Capabilities(virtual_time=True, rewind=True).declared() == ("virtual_time", "rewind")
    with pytest.raises(TypeError, match=r"Capabilities\.rewind must be True or False, got 1"):
        Capabilities(rewind=1)


def test_optional_hooks_have_safe_defaults_that_name_the_capability(rig_config):
    d = EchoDriver(rig_config)
    d.configure()
    d.activate()
    n = 3
    sp = np.zeros((n, 2))
    assert (
        d.exchange_block_speculative(
            sp, np.zeros((n, len(d.channels))), np.zeros(n), np.zeros(n, dtype=np.int64)
        )
        is None
    )
    assert d.t == 0.0  # nothing exchanged
    for call, cap in (
        (lambda: d.rewind(None), "rewind"),
        (d.snapshot_state, "state_snapshot"),
        (lambda: d.restore_state(b""), "state_snapshot"),
    ):
        with pytest.raises(
            CapabilityError,
            match=rf"driver 'echo' cannot .*: it does not "
            rf"declare the '{cap}' capability",
        ):
            call()
    d.close()


@pytest.mark.parametrize(
    ("caps", "methods", "match"),
    [
        (
            Capabilities(rewind=True),
            {},
            r"'rewind' capability but does not implement "
            r"exchange_block_speculative\(\), rewind\(\)",
        ),
        (
            Capabilities(rewind=True),
            {"rewind": lambda self, s: None},
            r"does not implement exchange_block_speculative\(\)$",
        ),
        (
            Capabilities(rewind=True),
            {"rewind": None, "exchange_block_speculative": None},
            r"does not implement exchange_block_speculative\(\), rewind\(\)",
        ),
        (
            Capabilities(state_snapshot=True),
            {"snapshot_state": lambda self: b""},
            r"'state_snapshot' capability but does not implement restore_state\(\)",
        ),
        (
            Capabilities(virtual_time=True, hardware_timed=True),
            {},
            "declares both virtual_time .* and hardware_timed",
        ),
        ({"virtual_time": True}, {}, "capabilities must be a drivers.base.Capabilities, got dict"),
    ],
)
def test_an_unsound_declaration_fails_when_the_class_is_defined(caps, methods, match):
    with pytest.raises(DriverError, match=rf"^driver 'Lab'\W.*{match}"):
        type("Lab", (EchoDriver,), {"driver_name": "Lab", "capabilities": caps, **methods})


def test_a_sound_declaration_with_its_methods_is_accepted(rig_config):
    class Rewinding(EchoDriver):
        capabilities = Capabilities(virtual_time=True, rewind=True, state_snapshot=True)

        def exchange_block_speculative(self, setpoints, values, timestamps, statuses):
            return None

        def rewind(self, snapshot):
            pass

        def snapshot_state(self):
            return b"state"

        def restore_state(self, state):
            self.restored = state

    d = Rewinding(rig_config)
    assert d.check_capabilities() is Rewinding.capabilities
    d.configure()
    assert d.snapshot_state() == b"state"
    d.close()


def test_a_declaration_set_per_instance_is_checked_before_any_io(rig_config):
    d = EchoDriver(rig_config)
    d.capabilities = Capabilities(state_snapshot=True)  # e.g. from a setting, without methods
    with pytest.raises(DriverError, match="'echo' declares the 'state_snapshot' capability"):
        d.configure()
    assert d.calls == [] and d.state is State.UNCONFIGURED


def test_a_driver_without_a_name_is_known_by_its_class_name():
    class MyLabRig(RigDriver):
        pass

    assert MyLabRig.driver_name == "MyLabRig"
    assert EchoDriver.driver_name == "echo"
    assert type("Sub", (EchoDriver,), {}).driver_name == "echo"  # inherits a chosen name
