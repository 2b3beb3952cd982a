"""Fixtures shared by the whole suite (the tests mirror the package: tests/<subpackage>/test_*.py).

- ``fake_dhd``: the fake Force Dimension SDK (``tests/fake_dhd/fake_dhd.c``, compiled once
  per session by :mod:`fakedhd`), loaded through ``SOFTNASH_DHD_LIB`` and reset per test;
- ``repo_root``, ``quick_yaml``, ``omega6_yaml``: the repository and its shipped protocols.

Helper modules that tests import (``fakedhd``) live beside this file; pytest puts this
folder on ``sys.path`` because it holds the rootmost ``conftest.py``.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from fakedhd import fake_dhd  # noqa: F401  (a fixture, for every test module)

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def repo_root() -> Path:
    """The repository's root folder."""
    return ROOT


@pytest.fixture(scope="session")
def quick_yaml() -> Path:
    """``protocols/quick.yaml``: the short protocol the session tests run."""
    return ROOT / "protocols" / "quick.yaml"


@pytest.fixture(scope="session")
def omega6_yaml() -> Path:
    """``protocols/softnash-omega6.yaml``: the paper's study protocol."""
    return ROOT / "protocols" / "softnash-omega6.yaml"
