"""Live monitoring over Eclipse Zenoh: the wire format (:mod:`.payload`),
session settings and key expressions (:mod:`.session`), the rig-side
publisher (:mod:`.publisher`), the reading of remote aborts and of the
identity behind them (:mod:`.abort`) and the subscriber side used by
``rigctl monitor`` (:mod:`.client`). The entry point for procedures is
:func:`rigctl.monitoring.attach.open_monitor`; the payload format is in
``docs/monitoring.md``."""

from rigctl.monitoring.payload import decode_json, decode_samples, encode_json, rig_info
from rigctl.monitoring.session import (
    KeyExpressions,
    build_zenoh_config,
    config_from_monitoring,
    resolve_prefix,
    rig_keys,
)

__all__ = [
    "KeyExpressions",
    "build_zenoh_config",
    "config_from_monitoring",
    "decode_json",
    "decode_samples",
    "encode_json",
    "resolve_prefix",
    "rig_info",
    "rig_keys",
]
