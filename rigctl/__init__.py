"""rigctl: a controller for two-post servohydraulic shaker rigs.

It iterates drive files until the rig reproduces road targets, computes
shaker drives from road profiles through the pitch-plane vehicle model of de
Pont, Thakur & Costache, records to MCAP and publishes live over Zenoh.
"""

from importlib import metadata as _metadata

try:
    __version__ = _metadata.version("rigctl")
except _metadata.PackageNotFoundError:  # running from a source tree without install
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
