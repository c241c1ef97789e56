"""Shared fixtures of the mtnftc test suite."""

from __future__ import annotations

import copy
import signal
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


def _sigint_default() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.fixture(scope="session")
def sigint_default():
    """Return the ``preexec_fn`` of a child process that a test interrupts with SIGINT.

    A process started in the background of a shell (or by a runner that does so) inherits
    SIGINT ignored, and Python then installs no ``KeyboardInterrupt`` handler: the
    child would rightly not see the signal. The child gets SIGINT's default disposition,
    as a command started from a terminal has it.
    """
    return _sigint_default
