"""Every file of the rejection table through the CLI: exit 2, one line, nothing written."""

from __future__ import annotations

import pytest
from click.testing import CliRunner
from test_rejections import FILE_CASES, _ids

from mtnftc.cli import cli


@pytest.mark.parametrize(("case", "change", "key", "word"), FILE_CASES, ids=_ids(FILE_CASES))
def test_run_refuses_and_writes_nothing(case, change, key, word, tmp_path, example1_text):
    path = tmp_path / f"bad-{case}.toml"
    path.write_text(change(example1_text), encoding="utf-8")
    out = tmp_path / "out"
    res = CliRunner().invoke(cli, ["run", str(path), "--out", str(out)])
    assert res.exit_code == 2, res.output
    lines = res.stderr.splitlines()
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("mtnftc: error: ")
    assert path.name in lines[0] and key in lines[0] and word in lines[0], lines[0]
    assert "Traceback" not in res.output
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]
