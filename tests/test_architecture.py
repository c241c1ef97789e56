"""The package's architecture, enforced: its layers, no import circles, the CLI on the public API.

The layers and the acyclic contract are import-linter's (``[tool.importlinter]`` in
pyproject.toml): a module may import its own layer and those below, never one above,
and no set of sibling modules or packages imports each other in a circle, at any depth
(function-level imports count; imports under ``TYPE_CHECKING`` do not, as they never
run). docs/architecture.md draws the layers.
"""

from __future__ import annotations

import importlib
import importlib.util
import io
import sys
import warnings
from contextlib import redirect_stdout
from pathlib import Path

import pytest

grimp = pytest.importorskip("grimp")
pytest.importorskip("importlinter")

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def graph():
    return grimp.build_graph(
        "mtnftc", include_external_packages=False, exclude_type_checking_imports=True
    )


def test_import_contracts_are_kept():
    from importlinter.application.use_cases import lint_imports
    from importlinter.configuration import configure

    configure()  # the adapters (file system, grimp) the use cases read through

    out = io.StringIO()
    with redirect_stdout(out):
        kept = lint_imports(str(ROOT / "pyproject.toml"), cache_dir=None, no_logo=True)
    assert kept, out.getvalue()


def test_the_contracts_are_the_layers_of_the_docs():
    """The layers in pyproject.toml are the ones docs/architecture.md lists, in its order."""
    architecture = _architecture()
    config = architecture.tomllib.loads((ROOT / "pyproject.toml").read_text())
    contracts = config["tool"]["importlinter"]["contracts"]
    (layers,) = [c["layers"] for c in contracts if c["type"] == "layers"]
    assert {c["type"] for c in contracts} == {"layers", "acyclic_siblings"}
    doc = (ROOT / "docs" / "architecture.md").read_text()
    positions = []
    for layer in layers:
        for name in (n.strip() for n in layer.split("|")):
            assert f"`mtnftc.{name}`" in doc, f"docs/architecture.md does not name mtnftc.{name}"
            positions.append(doc.index(f"| `mtnftc.{name}`"))
    assert positions == sorted(positions), "the table lists the layers in another order"


def _architecture():
    """Import docs/architecture.py (the picture's script)."""
    spec = importlib.util.spec_from_file_location(
        "architecture", ROOT / "docs" / "architecture.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _private(module: str) -> bool:
    return any(part.startswith("_") and part != "__init__" for part in module.split(".")[1:])


def test_the_command_line_imports_only_public_modules(graph):
    """Every module the CLI imports, outside the CLI itself, is public (no ``_`` part)."""
    cli = {m for m in graph.modules if m == "mtnftc.cli" or m.startswith("mtnftc.cli.")}
    bad = []
    for module in sorted(cli):
        for imported in sorted(graph.find_modules_directly_imported_by(module)):
            if imported not in cli and _private(imported):
                lines = graph.get_import_details(importer=module, imported=imported)
                bad.append(f"{module} -> {imported}: {[d['line_contents'] for d in lines]}")
    assert not bad, "\n".join(bad)


def test_the_check_sees_a_private_import():
    """The rule above, on a module known to import private ones (it can fail)."""
    assert _private("mtnftc.simulation.engines._kernels")
    assert not _private("mtnftc.simulation.engines.compiled")
    assert not _private("mtnftc.cli.__init__")


@pytest.mark.parametrize(
    ("old", "new"),
    [
        ("mtnftc.baselines", "mtnftc.control.baselines"),
        ("mtnftc.scenario_file", "mtnftc.scenario.files"),
        ("mtnftc.engines.compiled", "mtnftc.simulation.engines.compiled"),
        ("mtnftc.closed_loop", "mtnftc.simulation.engines.closed_loop"),
        ("mtnftc.reference", "mtnftc.system.reference_signal"),
    ],
)
def test_old_import_paths_give_the_moved_module_with_a_warning(old, new):
    top = ".".join(old.split(".")[:2])  # mtnftc.engines of mtnftc.engines.compiled
    for name in [m for m in sys.modules if m == top or m.startswith(top + ".")]:
        del sys.modules[name]  # imported under its old name by an earlier test
    with pytest.warns(DeprecationWarning, match=f"{old} is now {new}"):
        module = importlib.import_module(old)
    assert module is importlib.import_module(new)  # one module, not a second copy
    assert module.__spec__.name == new  # still its own spec (importlib.resources reads it)


def test_an_old_path_leaves_the_package_readable_as_a_package():
    """After ``import mtnftc.engines``, the engines' data files are still found by name."""
    from importlib import resources

    sys.modules.pop("mtnftc.engines", None)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        importlib.import_module("mtnftc.engines")
    folder = resources.files("mtnftc.simulation.engines")  # a TypeError if its spec was lost
    assert folder.joinpath("_layout.py").is_file()


def test_an_old_path_does_not_hide_the_function_of_its_name():
    """``import mtnftc.simulate`` (the old module) leaves ``mtnftc.simulate`` the function."""
    import mtnftc

    sys.modules.pop("mtnftc.simulate", None)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        importlib.import_module("mtnftc.simulate")
        importlib.import_module("mtnftc.sweep")
    assert callable(mtnftc.simulate) and mtnftc.simulate.__name__ == "simulate"
    assert callable(mtnftc.sweep) and mtnftc.sweep.__name__ == "sweep"


def test_a_name_that_never_existed_is_still_an_import_error():
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module("mtnftc.no_such_module")
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module("mtnftc.engines.no_such_module")


def test_the_picture_of_the_layers_is_the_import_graph(graph):
    """docs/architecture.md's picture is drawn from this edge list, which must be today's."""
    architecture = _architecture()
    recorded = (ROOT / "docs" / "figures" / "architecture.txt").read_text()
    assert architecture.edge_text(graph) == recorded, (
        "the packages' imports changed: python docs/architecture.py redraws the picture"
    )
