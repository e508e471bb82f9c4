"""Test programmes: a suspension's rating on the rig.

A programme (:mod:`~rigctl.programme.config`, a TOML file) lists roads
(profile files or ISO 8608 classes with seeds), speeds and vehicle loads;
:func:`~rigctl.programme.run.run_programme` runs, per load, an
identification, then for every road at every speed the target from the
road, the drive iteration and the assessment of the wheel forces, then the
bounce test, into one directory that a second run resumes
(:mod:`~rigctl.programme.state`). :mod:`~rigctl.programme.report` writes the
table a lab hands over, and compares two programmes.
"""

from rigctl.programme.config import LoadCase, ProgrammeConfig, RoadSpec, load_programme
from rigctl.programme.run import ProgrammeResult, check_programme, run_programme

__all__ = [
    "LoadCase",
    "ProgrammeConfig",
    "ProgrammeResult",
    "RoadSpec",
    "check_programme",
    "load_programme",
    "run_programme",
]
