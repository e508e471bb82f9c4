"""Shared fixtures: the real data files of the developers' test data (a sibling
folder ``shared/data`` of the repository, absent from a user's clone: those
tests skip) and a default rig."""

from __future__ import annotations

from pathlib import Path

import pytest

# The driver conformance suite is a helper module, not a test file: ask pytest
# to rewrite its asserts too so that failures show the compared values.
pytest.register_assert_rewrite("conformance")

ROOT = Path(__file__).resolve().parent.parent
SHARED_DATA = ROOT.parent / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The folder of real test files; tests that need it skip when it is absent
    (for example when the tests run from an installed package)."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"shared test data not found at {SHARED_DATA}")
    return SHARED_DATA


@pytest.fixture(scope="session")
def rpc3_dir(shared_data: Path) -> Path:
    d = shared_data / "rpc3"
    if not d.is_dir():
        pytest.skip(f"RPC III test files not found at {d}")
    return d


@pytest.fixture
def rig_config():
    """The built-in simulated rig configuration (fresh copy per test)."""
    from rigctl.config import load_rig_config

    return load_rig_config(env={})


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return ROOT
