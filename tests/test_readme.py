"""The README's Python examples run as written."""

from __future__ import annotations

import re
from pathlib import Path

import matplotlib
import pytest

matplotlib.use("Agg")

README = Path(__file__).resolve().parents[1] / "README.md"
BLOCKS = re.findall(r"```python\n(.*?)```", README.read_text(encoding="utf-8"), re.S)


@pytest.mark.slow
@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_readme_python_block_runs(index, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    exec(compile(BLOCKS[index], f"README block {index}", "exec"), namespace)  # our own README
    res = namespace.get("res")
    if res is not None:
        assert res.status == "completed"
        assert all(held for _, held, _ in res.claims())


QUICKSTART = re.search(r"## Quickstart.*?```\n(.*?)```", README.read_text(encoding="utf-8"), re.S)


def test_readme_quickstart_commands_run(tmp_path, monkeypatch):
    """The Quickstart's commands that do not simulate run in order, as written."""
    import shlex

    from click.testing import CliRunner

    from mtnftc.cli import cli

    monkeypatch.chdir(tmp_path)
    lines = [ln.split("#")[0].strip() for ln in QUICKSTART.group(1).splitlines()]
    ran = []
    for line in lines:
        words = shlex.split(line)
        assert words[0] == "mtnftc", line
        if words[1] in ("list", "show", "init", "validate"):
            res = CliRunner().invoke(cli, words[1:])
            assert res.exit_code == 0, (line, res.output)
            ran.append(words[1])
    assert ran == ["list", "show", "init", "validate"]  # init makes the file validate reads


def test_readme_has_python_examples():
    assert len(BLOCKS) >= 2
