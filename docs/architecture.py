"""Draw docs/figures/architecture.png, mtnftc's layers, from the package's import graph.

``python docs/architecture.py`` reads the imports with grimp (function-level imports
included, ``TYPE_CHECKING`` ones not), writes the edges between the layers' packages
to docs/figures/architecture.txt (tests/test_architecture.py checks that it is today's)
and draws them: one row per layer of pyproject.toml's contract, top to bottom, each
package a box that lists its modules, and beside them the matrix of which package
imports which.
"""

from __future__ import annotations

from pathlib import Path

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
FIGURE = ROOT / "docs" / "figures" / "architecture.png"
EDGES = ROOT / "docs" / "figures" / "architecture.txt"


def layers() -> list[list[str]]:
    """Return the layers of the contract, top first, each a list of ``mtnftc.X`` names."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    (spec,) = [c["layers"] for c in config["contracts"] if c["type"] == "layers"]
    return [[f"mtnftc.{n.strip()}" for n in layer.split("|")] for layer in spec]


def _unit(module: str, units: list[str]) -> str | None:
    for unit in units:
        if module == unit or module.startswith(unit + "."):
            return unit
    return None


def edges(graph) -> list[tuple[str, str]]:
    """Return the (importer, imported) pairs of layer packages, sorted."""
    units = [u for layer in layers() for u in layer]
    pairs = set()
    for module in graph.modules:
        a = _unit(module, units)
        if a is None:
            continue
        for imported in graph.find_modules_directly_imported_by(module):
            b = _unit(imported, units)
            if b is not None and b != a:
                pairs.add((a, b))
    return sorted(pairs)


def edge_text(graph) -> str:
    """Return the edge list as docs/figures/architecture.txt holds it."""
    head = "# mtnftc's imports between its layers' packages (python docs/architecture.py)\n"
    return head + "".join(f"{a} -> {b}\n" for a, b in edges(graph))


def _contents(unit: str, graph) -> list[str]:
    """Return the names directly inside ``unit`` (modules and subpackages), public first."""
    prefix = unit + "."
    names = {m[len(prefix) :].split(".")[0] for m in graph.modules if m.startswith(prefix)}
    names.discard("__main__")
    return sorted(names, key=lambda n: (n.startswith("_"), n))


def draw(graph, path: Path = FIGURE) -> Path:
    """Draw the layers (left) and the imports between their packages (right) into ``path``.

    The right panel is a dependency structure matrix: a row's package imports each
    column's package marked in it. Packages are in layer order, top layer first, so a
    mark left of the diagonal would be a lower layer importing a higher one.
    """
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure
    from matplotlib.patches import FancyBboxPatch, Rectangle

    rows = layers()
    units = [u for layer in rows for u in layer]
    index = {u: i for i, u in enumerate(units)}
    fig = Figure(figsize=(12, 6.4))
    left = fig.add_axes((0.01, 0.02, 0.5, 0.93))
    left.set_xlim(0, 1)
    left.set_ylim(-0.6, len(rows) - 0.4)
    left.axis("off")
    left.set_title("layers, top to bottom: a layer imports only those below it", fontsize=10)
    for r, layer in enumerate(rows):
        y = len(rows) - 1 - r
        width = 0.86 / len(layer) - 0.02
        for k, unit in enumerate(layer):
            x = 0.1 + (k + 0.5) * 0.86 / len(layer)
            left.add_patch(
                FancyBboxPatch(
                    (x - width / 2, y - 0.36),
                    width,
                    0.72,
                    boxstyle="round,pad=0.01",
                    facecolor="#eef3f8",
                    edgecolor="#4a6a8a",
                )
            )
            inside = ", ".join(_contents(unit, graph))
            name = unit[len("mtnftc.") :].replace("_", "\\_")
            label = "$\\bf{" + name + "}$"
            if inside:
                label += "\n" + _wrap(inside, width)
            left.text(x, y, label, ha="center", va="center", fontsize=7.5)
        left.text(0.0, y, str(r + 1), ha="left", va="center", fontsize=9, color="#777777")
    right = fig.add_axes((0.62, 0.2, 0.36, 0.72))
    n = len(units)
    for i in range(n):
        right.add_patch(Rectangle((i - 0.5, i - 0.5), 1, 1, color="#dddddd"))
    for a, b in edges(graph):
        right.plot(index[b], index[a], "s", color="#2b5d8a", markersize=9)
    short = [u[len("mtnftc.") :] for u in units]
    right.set_xticks(range(n), short, rotation=60, ha="right", fontsize=8)
    right.set_yticks(range(n), short, fontsize=8)
    right.set_xlim(-0.5, n - 0.5)
    right.set_ylim(n - 0.5, -0.5)
    right.set_xlabel("imported", fontsize=9)
    right.set_ylabel("importer", fontsize=9)
    right.set_title("a row imports the columns marked: all right of the diagonal", fontsize=10)
    right.grid(True, color="#eeeeee", linewidth=0.5)
    right.set_axisbelow(True)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


def _wrap(text: str, width: float) -> str:
    import textwrap

    return "\n".join(textwrap.wrap(text, max(20, int(width * 150))))


def main() -> None:
    """Write the edge list and draw the picture."""
    import grimp

    graph = grimp.build_graph(
        "mtnftc", include_external_packages=False, exclude_type_checking_imports=True
    )
    EDGES.write_text(edge_text(graph))
    print(draw(graph))
    print(EDGES)


if __name__ == "__main__":
    main()
