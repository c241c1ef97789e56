"""The records of `mtnftc show` and `validate` (mtnftc.cli._checked): same answers, no SymPy."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

import mtnftc
from mtnftc.cli import _checked
from mtnftc.cli._checked import check
from mtnftc.errors import ScenarioError
from mtnftc.scenario import files as scenario_file

# q_m = 0.9 is above h_{1,1}(x(0)) = 0.1 cos(0.01) + 0.8 = 0.899995: a warning, not an error
WARNS = ["controller.q_m=0.9", "simulation.t_final=20"]
WARNING = "0.9 exceeds h_{1,1}(x(0)) = 0.899995"
HEAVY = ("sympy", "mpmath", "numpy", "scipy", "numba", "matplotlib")


@pytest.fixture
def cache(tmp_path, monkeypatch) -> Path:
    """A new, empty cache folder of this test (records go to its ``scenarios``)."""
    folder = tmp_path / "cache"
    monkeypatch.setenv("MTNFTC_CACHE_DIR", str(folder))
    return folder


def records(cache: Path) -> list[Path]:
    return sorted((cache / "scenarios").glob("*.json"))


def cli(args: list[str], cache: Path) -> tuple[subprocess.CompletedProcess, list[str]]:
    """Run the CLI in a new process; return it and the heavy libraries it imported."""
    code = (
        "import sys\nfrom mtnftc.cli import main\n"
        f"status = main({args!r})\n"
        f"print('HEAVY', [m for m in {HEAVY!r} if m in sys.modules], file=sys.stderr)\n"
        "sys.exit(status)\n"
    )
    env = {**os.environ, "MTNFTC_CACHE_DIR": str(cache)}
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120
    )
    *stderr, heavy = proc.stderr.splitlines()
    proc.stderr = "\n".join(stderr)
    return proc, json.loads(heavy.removeprefix("HEAVY ").replace("'", '"'))


def test_validate_and_show_again_answer_the_same_without_sympy(tmp_path, cache):
    user = tmp_path / "my-system.toml"
    user.write_bytes(mtnftc.builtin_scenarios()["paper-example-1"].read_bytes())
    set_args = [a for s in WARNS for a in ("--set", s)]
    for command in (["validate", str(user), *set_args], ["show", str(user)]):
        first, heavy_first = cli(command, cache)
        again, heavy_again = cli(command, cache)
        assert first.returncode == again.returncode == 0, first.stderr
        assert "sympy" in heavy_first and heavy_again == []
        assert (again.stdout, again.stderr) == (first.stdout, first.stderr)
        if command[0] == "validate":  # the warning of the build, printed again from the record
            assert again.stderr.count("mtnftc: warning:") == 1 and WARNING in again.stderr
    assert len(records(cache)) == 2
    # the same file with other bytes is another input: built again, with SymPy
    user.write_text(user.read_text().replace("xi_0 = 3.0", "xi_0 = 2.5"))
    changed, heavy = cli(["show", str(user)], cache)
    assert "sympy" in heavy and "xi_0 = 2.5" in changed.stdout and len(records(cache)) == 3


def test_an_invalid_input_is_never_recorded(cache):
    for _ in range(2):
        with pytest.raises(ScenarioError, match=r"controller\.q_m: 1\.5 exceeds h_\{2,1\} = 1 "):
            check("paper-example-1", ["controller.q_m=1.5"])
    assert records(cache) == []


def test_a_record_holds_what_the_scenario_gives(cache):
    with pytest.warns(UserWarning, match=r"0\.9 exceeds h_\{1,1\}\(x\(0\)\)"):
        sc = mtnftc.load_scenario("paper-example-1", WARNS)
    got = check("paper-example-1", WARNS)
    assert got.toml == mtnftc.scenario_to_toml(sc)
    assert list(got.derived) == sc.derived() and list(got.breakpoints) == sc.breakpoints()
    assert (got.name, got.n, got.p, got.s, got.t_final) == ("paper-example-1", 3, 2, 2, 20.0)
    assert len(got.warnings) == 1 and WARNING in got.warnings[0]
    # phase 1 from t = 15: h'_{n,1} = w_1 hbar_1 rho_1 = 0.5 * 4 * 1, locked sum 2 * 10
    assert got.derived[2] == {
        "phase": 1,
        "start": 15.0,
        "mode": 1,
        "h_prime": 2.0,
        "locked_sum": 20.0,
    }


def test_a_recorded_input_is_not_built_again(cache, monkeypatch):
    first = check("paper-example-2", ["funnel.a=1.5"])
    monkeypatch.setattr(scenario_file, "scenario_from_dict", _must_not_build)
    assert check("paper-example-2", ["funnel.a=1.5"]) == first
    with pytest.raises(AssertionError, match="built again"):  # another input: built
        check("paper-example-2", ["funnel.a=1.25"])


def _must_not_build(*args, **kwargs):
    raise AssertionError("built again")


@pytest.mark.parametrize(
    "damage",
    [
        lambda r: "{ not json",
        lambda r: json.dumps({**r, "key": "0" * 64}),
        lambda r: json.dumps({**r, "checked": {**r["checked"], "n": "3"}}),
        lambda r: json.dumps({**r, "checked": {**r["checked"], "t_final": "50.0"}}),
        lambda r: json.dumps({**r, "checked": {**r["checked"], "derived": [{"phase": 0}]}}),
        lambda r: json.dumps({**r, "checked": {**r["checked"], "extra": 1}}),
        lambda r: json.dumps({**r, "checked": None}),
    ],
)
def test_a_damaged_record_is_ignored_and_written_again(cache, damage):
    good = check("paper-example-2")
    (path,) = records(cache)
    record = json.loads(path.read_text())
    path.write_text(damage(record))
    assert check("paper-example-2") == good
    assert json.loads(path.read_text()) == record


def test_the_key_names_the_dict_its_order_the_source_and_the_code(monkeypatch, tmp_path):
    data = {"a": 1.0, "b": [1, "x"]}
    key = _checked._key(data, "f.toml")
    assert key == _checked._key({"a": 1.0, "b": [1, "x"]}, "f.toml")
    others = [
        ({"a": 1, "b": [1, "x"]}, "f.toml"),  # 1 and 1.0 are other TOML values
        ({"a": True, "b": [1, "x"]}, "f.toml"),
        ({"b": [1, "x"], "a": 1.0}, "f.toml"),
        ({"a": 1.0, "b": [1, "x"]}, "f.toml (with --set)"),
    ]
    assert len({key, *(_checked._key(*other) for other in others)}) == 5
    # a copy of the package with one byte changed is other code
    package = tmp_path / "mtnftc"
    shutil.copytree(
        Path(_checked.__file__).parents[1], package, ignore=shutil.ignore_patterns("*.pyc")
    )
    monkeypatch.setattr(_checked, "__file__", str(package / "cli" / "_checked.py"))
    _checked._environment.cache_clear()
    try:
        same = _checked._key(data, "f.toml")
        funnel = package / "system" / "funnel.py"  # a module of another layer
        funnel.write_text(funnel.read_text() + "\n")
        _checked._environment.cache_clear()
        changed = _checked._key(data, "f.toml")
    finally:
        _checked._environment.cache_clear()
    assert same == key and changed != key


def test_a_toml_date_is_checked_but_not_recorded(cache):
    with pytest.raises(ScenarioError, match="name: expected a string, got date"):
        check("paper-example-2", ["name=2026-12-15"])
    assert _checked._key({"name": __import__("datetime").date(2026, 12, 15)}, "f") is None


def test_the_least_recently_used_records_go(cache, monkeypatch):
    monkeypatch.setattr(_checked, "MAX_RECORDS", 2)
    for a in (1.5, 1.25, 1.5, 1.75):  # 1.5 used again after 1.25: 1.25 goes
        check("paper-example-2", [f"funnel.a={a}"])
        time.sleep(0.05)  # file times advance in ticks of the kernel's clock (1-10 ms)
    kept = sorted(json.loads(p.read_text())["checked"]["toml"] for p in records(cache))
    assert len(kept) == 2 and not any("a = 1.25\n" in text for text in kept)
    assert sum("a = 1.5\n" in text for text in kept) == 1


def test_an_untrusted_cache_folder_is_not_used_and_nothing_is_said(cache, recwarn):
    cache.mkdir(mode=0o700)
    cache.chmod(0o777)  # other users can write to it
    try:
        assert check("paper-example-2").name == "paper-example-2"
    finally:
        cache.chmod(0o700)
    assert not (cache / "scenarios").exists() and len(recwarn) == 0


def test_building_imports_no_library_the_key_does_not_name():
    code = (
        "import sys\nbefore = set(sys.modules)\n"
        "import mtnftc\n"
        "for name in mtnftc.builtin_scenarios():\n"
        '    mtnftc.load_scenario(name, [\'switching={kind="random", min_dwell=0.5, '
        "max_dwell=2, seed=1}'])\n"
        "new = {m.split('.')[0] for m in set(sys.modules) - before}\n"
        "new -= {*sys.stdlib_module_names, 'mtnftc'}\n"  # and modules that are no files:
        "print(sorted(m for m in new if getattr(sys.modules[m], '__file__', None)))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    third_party = set(json.loads(out.stdout.replace("'", '"')))
    assert third_party == {"sympy", "mpmath", "numpy"} <= set(_checked.LIBRARIES), third_party


def test_cache_clear_removes_the_records(cache):
    check("paper-example-2")
    assert mtnftc.cache_info()["scenarios"]["entries"] == 1
    assert mtnftc.cache_clear() > 0 and records(cache) == []
