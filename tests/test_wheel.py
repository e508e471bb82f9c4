"""The wheel: built from the sources a release ships, it holds every module and
every file the code reads at run time, declares what pyproject.toml declares,
and runs (a CAN rig file checked against the shipped DBC, a drive played on the
simulated rig) from a folder that is not a source checkout."""

from __future__ import annotations

import email.parser
import json
import os
import shutil
import subprocess
import sys
import sysconfig
import tomllib
import zipfile
from pathlib import Path

import numpy as np
import pytest

from rigctl.io import read_time_history, write_time_history
from rigctl.signals import TimeHistory

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
PACKAGES = ("rigctl", "drivers")
# What a build needs: the packages, and the files pyproject.toml names.
SOURCES = ("pyproject.toml", "README.md", "LICENSE", *PACKAGES)

pytestmark = pytest.mark.slow  # a wheel build takes 20-30 s here


def _ignore(_dir: str, names: list[str]) -> set[str]:
    return {n for n in names if n == "__pycache__" or n.endswith((".pyc", ".egg-info"))}


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """A wheel built by pip (isolated build) from a copy of the sources."""
    src = tmp_path_factory.mktemp("src")
    for name in SOURCES:
        path = ROOT / name
        if path.is_dir():
            shutil.copytree(path, src / name, ignore=_ignore)
        else:
            shutil.copy2(path, src / name)
    out = tmp_path_factory.mktemp("wheel")
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "-w", str(out), str(src)],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    (whl,) = out.glob("rigctl-*.whl")
    return whl


@pytest.fixture(scope="module")
def unpacked(wheel, tmp_path_factory) -> Path:
    """The wheel's contents, as an installer lays them in site-packages."""
    dest = tmp_path_factory.mktemp("site")
    with zipfile.ZipFile(wheel) as zf:
        zf.extractall(dest)
    return dest


def _metadata(wheel: Path) -> email.message.Message:
    with zipfile.ZipFile(wheel) as zf:
        (name,) = [n for n in zf.namelist() if n.endswith(".dist-info/METADATA")]
        return email.parser.Parser().parsestr(zf.read(name).decode("utf-8"))


def test_wheel_holds_every_module_and_the_run_time_files(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    expected = {
        p.relative_to(ROOT).as_posix()
        for pkg in PACKAGES
        for p in (ROOT / pkg).rglob("*.py")
        if "__pycache__" not in p.parts
    }
    assert expected <= names, sorted(expected - names)
    # The files read at run time, and the PEP 561 markers.
    assert {"drivers/can/rig.dbc", "rigctl/py.typed", "drivers/py.typed"} <= names
    # Nothing else lands in site-packages: no tests, config or tools package.
    tops = {n.split("/", 1)[0] for n in names}
    assert tops == {*PACKAGES, f"rigctl-{PYPROJECT['project']['version']}.dist-info"}


def test_wheel_declares_what_pyproject_declares(wheel):
    meta = _metadata(wheel)
    project = PYPROJECT["project"]
    assert meta["Name"] == "rigctl" and meta["Version"] == project["version"]
    assert meta["Requires-Python"] == project["requires-python"]
    assert meta.get_all("Classifier") == project["classifiers"]
    requires = meta.get_all("Requires-Dist")
    base = sorted(r.replace(" ", "") for r in requires if "extra ==" not in r)
    assert base == sorted(d.replace(" ", "") for d in project["dependencies"])
    assert set(meta.get_all("Provides-Extra")) == set(project["optional-dependencies"])
    with zipfile.ZipFile(wheel) as zf:
        (ep,) = [n for n in zf.namelist() if n.endswith(".dist-info/entry_points.txt")]
        entry_points = zf.read(ep).decode("utf-8")
    assert "rigctl = rigctl.cli:main" in entry_points


def _run_from_wheel(unpacked: Path, cwd: Path, *argv: str) -> subprocess.CompletedProcess[str]:
    """``rigctl ARGV`` with the unpacked wheel first on the path.

    ``-S`` skips site processing, so the editable install of this checkout
    (a .pth file) cannot shadow the wheel; the dependencies come from this
    interpreter's site-packages.
    """
    deps = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(unpacked), *sorted(deps)])}
    env.pop("RIGCTL_CONFIG", None)
    code = (
        "import sys, rigctl, drivers\n"
        f"assert rigctl.__file__.startswith({str(unpacked)!r}), rigctl.__file__\n"
        f"assert drivers.__file__.startswith({str(unpacked)!r}), drivers.__file__\n"
        "from rigctl.cli import main\n"
        "sys.exit(main(sys.argv[1:]))\n"
    )
    return subprocess.run(
        [sys.executable, "-S", "-c", code, *argv],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )


def test_wheel_checks_a_can_rig_file_against_its_own_dbc(unpacked, tmp_path):
    # The example rig file names no DBC: the driver's default, shipped in the
    # wheel, is compiled by the check.
    rig = tmp_path / "can-rig.toml"
    shutil.copy2(ROOT / "config" / "can" / "example-socketcan.toml", rig)
    proc = _run_from_wheel(unpacked, tmp_path, "config", "check", "--json", str(rig))
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    assert report["valid"] is True and report["driver_class"] == "drivers.can.driver:CanDriver"
    # A DBC that is not there is bad configuration (exit 2), named.
    rig.write_text(
        rig.read_text(encoding="utf-8").replace(
            "[driver.settings]\n", '[driver.settings]\ndbc = "/nonexistent/rig.dbc"\n'
        ),
        encoding="utf-8",
    )
    proc = _run_from_wheel(unpacked, tmp_path, "config", "check", str(rig))
    assert proc.returncode == 2
    assert "/nonexistent/rig.dbc: DBC file not found" in proc.stderr


def test_wheel_plays_a_drive_on_the_simulated_rig(unpacked, tmp_path):
    fs = 1000.0
    t = np.arange(int(2.0 * fs)) / fs
    # Half-sine bumps (mm scale): they start and end at rest, within every limit.
    bump = 0.004 * np.sin(np.pi * t / t[-1]) ** 2
    drive = TimeHistory(fs, ["middle_drive", "rear_drive"], np.column_stack([bump, -bump]))
    write_time_history(tmp_path / "drive.csv", drive)
    proc = _run_from_wheel(
        unpacked, tmp_path, "play", "drive.csv", "--no-monitor", "-o", "response.mcap"
    )
    assert proc.returncode == 0, proc.stderr
    response = read_time_history(tmp_path / "response.mcap")
    assert response.sample_rate == fs
    # Ramp in, the drive, ramp out: the drive's samples are all in the record.
    assert response.n_samples >= drive.n_samples
