"""Shared fixtures of the mtnftc test suite."""

from __future__ import annotations

import copy
import sys

import pytest

from mtnftc import builtin_scenarios, load_scenario

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

EXAMPLES = ("paper-example-1", "paper-example-2")


@pytest.fixture(scope="session")
def example1_text() -> str:
    """The text of the built-in paper-example-1.toml."""
    return builtin_scenarios()["paper-example-1"].read_text(encoding="utf-8")


@pytest.fixture(scope="session")
def _example1_dict(example1_text) -> dict:
    return tomllib.loads(example1_text)


@pytest.fixture
def example1_dict(_example1_dict) -> dict:
    """A fresh deep copy of paper-example-1 as a dict."""
    return copy.deepcopy(_example1_dict)


@pytest.fixture(scope="session")
def example1():
    """The paper-example-1 scenario."""
    return load_scenario("paper-example-1")


@pytest.fixture(scope="session")
def example2():
    """The paper-example-2 scenario."""
    return load_scenario("paper-example-2")
