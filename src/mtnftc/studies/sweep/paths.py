"""Checking a sweep's key paths against a resolved scenario, saying why one cannot vary.

A path uses the grammar of ``mtnftc run --set`` (:func:`mtnftc.apply_overrides`):
dotted keys with ``[i]`` indices, counted from 0. It is checked against the scenario
as a full dict (:func:`mtnftc.scenario_to_dict`, every default filled in), so that
the message can say what the scenario has instead: ``actuators.faults[2]: the
scenario has 2 faults``, ``switching.seed: this scenario switches periodically; seeds
exist for random switching``.
"""

from __future__ import annotations

from dataclasses import asdict

from mtnftc._base.keypath import parse_key_path
from mtnftc.scenario.core import SimulationOptions
from mtnftc.system.implementation import Implementation

__all__ = ["check_path", "split_path", "value_at", "with_defaults"]

_SWITCHING = {
    "periodic": ("periodically", ("dwell", "sequence")),
    "schedule": ("on a schedule", ("times", "modes")),
    "random": ("randomly", ("min_dwell", "max_dwell", "seed", "initial_mode")),
}
_KIND_OF = {key: kind for kind, (_, keys) in _SWITCHING.items() for key in keys}
_PLURAL = {"seed": "seeds", "dwell": "dwells", "sequence": "sequences"}
_NOUNS = {"faults": "fault", "modes": "mode", "x0": "state", "rho": "actuator"}
_FAULT_KEYS = {"w": ("loss_of_effectiveness", "bias"), "value": ("lock_in_place", "bias")}


def split_path(path: str) -> list:
    """Return the parts of a key path (names and int indices); raise ValueError if malformed."""
    return list(parse_key_path(path))


def with_defaults(data: dict) -> dict:
    """Return the resolved scenario dict with the ``[implementation]`` table filled in.

    A scenario file writes ``[implementation]`` back only when it is not the default; a
    key path into it (``implementation.sample_time``) names a setting all the same, which
    setting it creates the table as a scenario file would, with the other defaults.
    """
    implementation = {**asdict(Implementation()), **data.get("implementation", {})}
    return {**data, "implementation": implementation}


def value_at(data: dict, path: str):
    """Return the value at ``path`` in ``data`` (:func:`with_defaults`); None if unset."""
    node = with_defaults(data)
    for part in split_path(path):
        if isinstance(node, dict):
            node = node.get(part)
        elif isinstance(node, list) and isinstance(part, int) and part < len(node):
            node = node[part]
        else:
            return None
    return node


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}" + ("" if n == 1 else "s")


def _missing_key(node: dict, name: str, parents: list) -> str:
    """Return why ``name`` is not a key of ``node`` (found at ``parents``)."""
    where = parents[-1] if parents else None
    if where == "switching" and name in _KIND_OF:
        how, _ = _SWITCHING.get(node.get("kind"), ("so", ()))
        what = _PLURAL.get(name, name)
        verb = "exist" if what != name else "exists"
        return f"this scenario switches {how}; {what} {verb} for {_KIND_OF[name]} switching"
    if parents[:1] == ["actuators"] and isinstance(where, int) and name in _FAULT_KEYS:
        kind = node.get("kind", "").replace("_", "-")
        wanted = " and ".join(k.replace("_", "-") for k in _FAULT_KEYS[name])
        return f"this fault is a {kind}; {name} exists for {wanted} faults"
    if where == "plant" and name == "external_fault":
        return "the scenario has no external fault"
    allowed = ", ".join(sorted(node))
    return f"no such key (allowed: {allowed})"


def _optional_fault_key(node: dict, name: str, walked: list) -> bool:
    """Return whether ``name`` is an optional key of the fault table ``node`` left unset."""
    from mtnftc.scenario.files import (
        _FAULT_KEYS as OWN,
    )  # each kind's own keys (lazily: start-up)

    if walked[:2] != ["actuators", "faults"] or len(walked) != 3:
        return False
    return name in ("until", "period", "repeat") or name in OWN.get(node.get("kind"), {})


def check_path(data: dict, path: str, *, leaf_may_be_new: bool = False) -> tuple[str, str] | None:
    """Return ``(key, reason)`` if ``path`` names nothing in ``data``, else None.

    Parameters
    ----------
    data
        The resolved scenario as a dict.
    path
        The key path.
    leaf_may_be_new
        Accept a last key that the table does not hold yet but may (an optional
        simulation option, a whole external-fault table).
    """
    try:
        parts = split_path(path)
    except ValueError:
        return path, "not a valid key path (dotted names with [i] indices, e.g. controller.mu[0])"
    node, walked, text = with_defaults(data), [], ""
    for depth, part in enumerate(parts):
        last = depth == len(parts) - 1
        if isinstance(part, int):
            text += f"[{part}]"
            if not isinstance(node, list):
                return text, "not a list: it has no index"
            if part >= len(node):
                noun = _NOUNS.get(walked[-1] if walked else "", "value")
                what = f"the scenario has {_count(len(node), noun)}"
                return text, what if noun != "value" else f"{what} here (indices count from 0)"
        else:
            text = f"{text}.{part}" if text else part
            if not isinstance(node, dict):
                return text, "not a table: it has no keys"
            if part not in node:
                if walked == ["simulation"] and part in SimulationOptions.__dataclass_fields__:
                    return None if last else (text, "not a table: it has no keys")
                if last and leaf_may_be_new and walked == ["plant"] and part == "external_fault":
                    return None
                if last and _optional_fault_key(node, part, walked):
                    return None
                return text, _missing_key(node, part, walked)
        node = node[part]
        walked.append(part)
    return None
