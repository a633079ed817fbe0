"""The house at a revision: the library's files as rooms (sized by their lines), its packages as floors, its
imports as arrows, drawn from the code's own imports (``ast``) at any git revision, beside a table.

    python studies/house.py --rev 0e27635 --rev HEAD --out benchmarks/results/house_cpu_2026-12-25

Writes, per revision, ``house_REV.png`` and a section of ``house.md``: files and lines per floor, the largest
rooms, the arrows between floors, the import circles among files (strongly connected sets), and the files
past the size rule (``tests/test_house.py``: 500 lines). Only ``chronogem/`` and ``c3po/`` are drawn (the
library users import); tests, studies and benchmarks are left out. ``tests/test_house.py`` checks the house's
rules on the same import graph (``module_imports``).
"""

from __future__ import annotations

import argparse
import ast
import os
import subprocess
from collections import defaultdict

PACKAGES = ("chronogem", "c3po")
SIZE_RULE = 500
NEAR = 0.95  # a file at 95 % of the size rule or more is drawn as near it (met by trimming, perhaps)


def files_at(rev: str) -> dict[str, str]:
    """path -> source of every .py file under the packages at git revision ``rev``."""
    names = subprocess.run(["git", "ls-tree", "-r", "--name-only", rev, "--", *PACKAGES], capture_output=True,
                           text=True, check=True).stdout.split()
    return {n: subprocess.run(["git", "show", f"{rev}:{n}"], capture_output=True, text=True, check=True).stdout
            for n in names if n.endswith(".py")}


def module_of(path: str) -> str:
    """'chronogem/envs/core.py' -> 'chronogem.envs.core'; a package's __init__.py -> the package."""
    parts = path[:-3].split("/")
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def module_imports(path: str, source: str, modules: set[str]) -> set[str]:
    """The project modules ``path`` imports, at any depth of the file (lazy imports included): a name imported
    from a package that is itself a module counts as that module, any other name as the package."""
    here = module_of(path).split(".")
    package = here if path.endswith("__init__.py") else here[:-1]
    found: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package[:len(package) - node.level + 1] + ([base] if base else []))
            names = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
        else:
            continue
        for name in names:
            while name and name not in modules:
                name = name.rpartition(".")[0]
            if name and name != module_of(path):
                found.add(name)
    return found


def floor_of(module: str, files: dict[str, str]) -> str:
    """The package a module's file lies in (a package's own __init__ lies on its floor)."""
    path = next(p for p in files if module_of(p) == module)
    return os.path.dirname(path).replace("/", ".")


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected sets of two or more modules (Tarjan's algorithm), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                out.append(sorted(group))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def house(rev: str) -> dict:
    """The rooms, floors, arrows and their summary at ``rev``."""
    files = files_at(rev)
    modules = {module_of(p) for p in files}
    graph = {module_of(p): module_imports(p, s, modules) for p, s in files.items()}
    lines = {module_of(p): s.count("\n") for p, s in files.items()}
    floor = {m: floor_of(m, files) for m in modules}
    between: dict[tuple[str, str], int] = defaultdict(int)
    for m, targets in graph.items():
        for t in targets:
            if floor[m] != floor[t]:
                between[(floor[m], floor[t])] += 1
    return {"rev": rev, "graph": graph, "lines": lines, "floor": floor, "between": dict(between),
            "circles": circles(graph)}


def draw(h: dict, path: str) -> None:
    """Floors as bands (the packages users import on top), rooms as boxes as wide as their lines, arrows from
    importer to imported."""
    from matplotlib.patches import Rectangle

    from chronogem.files import save_png
    from chronogem.plots import pyplot

    plt = pyplot()
    floors = sorted(set(h["floor"].values()), key=lambda f: (not f.startswith("c3po"), f.count("."), f))
    place: dict[str, tuple[float, float]] = {}
    fig, ax = plt.subplots(figsize=(18, 1.3 * len(floors) + 1))
    width = max(sum(h["lines"][m] for m in h["floor"] if h["floor"][m] == f) for f in floors) * 1.05
    for row, f in enumerate(floors):
        y = len(floors) - 1 - row
        ax.add_patch(Rectangle((0, y - 0.45), width, 0.9, color="0.93", zorder=0))
        ax.text(-width * 0.01, y, f, ha="right", va="center", fontsize=9)
        x = 0.0
        for m in sorted((m for m in h["floor"] if h["floor"][m] == f), key=lambda m: -h["lines"][m]):
            n = h["lines"][m]
            colour = "#f4a6a6" if n > SIZE_RULE else "#f4d7a6" if n >= NEAR * SIZE_RULE else "#a6c8f4"
            ax.add_patch(Rectangle((x, y - 0.3), n, 0.6, facecolor=colour,
                                   edgecolor="k", lw=0.4, zorder=2))
            if n > width * 0.025:
                ax.text(x + n / 2, y, m.rpartition(".")[2], ha="center", va="center", fontsize=6, rotation=90,
                        zorder=3)
            place[m] = (x + n / 2, y)
            x += n
    for m, targets in h["graph"].items():
        for t in targets:
            (x0, y0), (x1, y1) = place[m], place[t]
            ax.annotate("", (x1, y1), (x0, y0), zorder=1,
                        arrowprops=dict(arrowstyle="->", lw=0.3, alpha=0.25, color="k",
                                        connectionstyle="arc3,rad=0.15" if y0 == y1 else "arc3"))
    ax.set_xlim(-width * 0.12, width)
    ax.set_ylim(-0.6, len(floors) - 0.4)
    ax.axis("off")
    arrows = sum(map(len, h["graph"].values()))
    ax.set_title(f"the house at {h['rev']}: {len(h['graph'])} rooms (files, width = lines; red: over "
                 f"{SIZE_RULE}, orange: {NEAR * SIZE_RULE:.0f} or more), {len(floors)} floors (packages), {arrows} "
                 f"arrows (imports), "
                 f"{len(h['circles'])} import circle(s)", fontsize=10)
    save_png(path, fig)
    plt.close(fig)


def section(h: dict, picture: str) -> str:
    """The markdown of one revision."""
    from chronogem.report import markdown_table

    floors = sorted(set(h["floor"].values()))
    rows = [[f, sum(1 for m in h["floor"] if h["floor"][m] == f),
             sum(h["lines"][m] for m in h["floor"] if h["floor"][m] == f),
             max(h["lines"][m] for m in h["floor"] if h["floor"][m] == f)] for f in floors]
    big = sorted(((h["lines"][m], m) for m in h["lines"]), reverse=True)[:8]
    arrows = sum(map(len, h["graph"].values()))
    out = [f"## {h['rev']}", "", f"![the house at {h['rev']}]({picture})", "",
           f"{len(h['graph'])} files, {sum(h['lines'].values())} lines, {arrows} imports among them, "
           f"{sum(h['between'].values())} between floors; files over {SIZE_RULE} lines: "
           f"{sum(1 for n in h['lines'].values() if n > SIZE_RULE)}, at {NEAR * SIZE_RULE:.0f} or more: "
           f"{sum(1 for n in h['lines'].values() if n >= NEAR * SIZE_RULE)}; import circles: "
           f"{'; '.join(' <-> '.join(c) for c in h['circles']) or 'none'}.", "",
           markdown_table(["floor", "files", "lines", "largest file"], rows), "",
           "Largest files: " + ", ".join(f"{m} ({n})" for n, m in big) + ".", "",
           markdown_table(["from floor", "to floor", "imports"],
                          [[a, b, n] for (a, b), n in sorted(h["between"].items())]), ""]
    return "\n".join(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rev", action="append", required=True, help="git revision (repeat: before, after)")
    parser.add_argument("--out", required=True, help="folder: house.md, house_REV.png")
    args = parser.parse_args()
    from chronogem.files import write_text

    os.makedirs(args.out, exist_ok=True)
    parts = ["# The house, drawn from the code's imports", "",
             f"`python studies/house.py {' '.join('--rev ' + r for r in args.rev)} --out {args.out}`", ""]
    for rev in args.rev:
        h = house(rev)
        name = subprocess.run(["git", "rev-parse", "--short", rev], capture_output=True, text=True,
                              check=True).stdout.strip()
        h["rev"] = f"{rev} ({name})" if name != rev else rev
        picture = f"house_{name}.png"
        draw(h, os.path.join(args.out, picture))
        parts.append(section(h, picture))
    write_text(os.path.join(args.out, "house.md"), "\n".join(parts))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
