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


class CountedCalls:
    """A batch's compiled calls (``batch._call``, on all threads), counted.

    With ``stop_at``, a Ctrl-C is seen as that call returns: Python sees a Ctrl-C that
    arrived during a compiled call only once the call has returned, so the call has
    then run its whole sub-batch (on every thread, its pieces).
    """

    def __init__(self, real, stop_at: int):
        self.real, self.calls, self.stop_at = real, 0, stop_at

    def __call__(self, *args):
        self.calls += 1
        self.real(*args)
        if self.calls == self.stop_at:
            raise KeyboardInterrupt


@pytest.fixture
def count_calls(monkeypatch):
    """Return ``count(stop_at=0)``, which counts the batch's calls from then on."""
    from mtnftc.simulation import batch

    def count(stop_at: int = 0) -> CountedCalls:
        fake = CountedCalls(batch._call, stop_at)
        monkeypatch.setattr(batch, "_call", fake)
        return fake

    return count
