"""The house's rules, checked on the source (no import runs): the packages' import graph has no circle,
``chronogem`` never imports ``c3po``, JAX and torch exchange arrays only in ``chronogem/bridge.py``,
imports sit at the top of their files unless they are heavy optional dependencies, and no file or function
outgrows one idea."""

from __future__ import annotations

import ast
import os

import pytest

from studies.house import module_imports

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PACKAGES = ("chronogem", "c3po")
MAX_FILE_LINES = 500
MAX_FUNCTION_LINES = 60
# The only imports allowed inside functions: heavy dependencies that a run may not need, each for a reason.
LAZY_MODULES = {
    "matplotlib": "plotting, only when a picture is drawn",
    "PIL": "image files, only when rendering",
    "imageio": "video files, only when rendering",
    "imageio_ffmpeg": "video encoding, only when rendering",
    "mujoco": "MuJoCo's renderer, only when rendering",
    "chronogem.envs.locomotion": "MuJoCo and MJX take seconds to load: the maze never needs them",
    "torch.utils.tensorboard": "the optional TensorBoard writer",
    "nflows": "a flow library, loaded only for the backend in use",
    "zuko": "a flow library, loaded only for the backend in use",
    "gymnasium": "its MJCF assets, read only when a body is built",
}


def _modules() -> dict[str, str]:
    """Dotted module name -> file, for every module of the packages."""
    found = {}
    for package in PACKAGES:
        for folder, _, files in os.walk(os.path.join(ROOT, package)):
            for f in files:
                if f.endswith(".py"):
                    path = os.path.join(folder, f)
                    name = os.path.relpath(path, ROOT)[:-3].replace(os.sep, ".")
                    found[name.removesuffix(".__init__")] = path
    return found


MODULES = _modules()


def _tree(path: str) -> ast.Module:
    with open(path) as f:
        return ast.parse(f.read(), path)


def _imports(module: str) -> set[str]:
    """The project modules ``module`` imports, anywhere in its file (TYPE_CHECKING blocks included, since a
    circle through annotations is still a circle): the graph ``studies/house.py`` draws."""
    with open(MODULES[module]) as f:
        return module_imports(os.path.relpath(MODULES[module], ROOT), f.read(), set(MODULES))


GRAPH = {m: _imports(m) for m in MODULES}


def _cycle() -> list[str] | None:
    """One import circle of the graph, or None. A package's ``__init__`` is left out of the edges into it
    (importing ``chronogem.envs.core`` runs ``chronogem/envs/__init__``, which re-exports; that is not a
    dependency of the module on its siblings)."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for n in sorted(GRAPH[m]):
            if m.startswith(n + "."):  # a module importing its own package's __init__
                continue
            if state.get(n) == 1:
                return stack[stack.index(n):] + [n]
            if n not in state and (found := visit(n)):
                return found
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(GRAPH):
        if m not in state and (found := visit(m)):
            return found
    return None


def test_the_import_graph_has_no_circle() -> None:
    assert _cycle() is None, " -> ".join(_cycle() or [])


def test_chronogem_never_imports_c3po() -> None:
    offenders = {m: sorted(n for n in GRAPH[m] if n.split(".")[0] == "c3po") for m in GRAPH if m.startswith("chronogem")}
    assert not {m: v for m, v in offenders.items() if v}


def _calls(tree: ast.AST) -> list[tuple[ast.Call, str]]:
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            out.append((node, ast.unparse(node.func)))
    return out


def test_jax_and_torch_meet_only_in_the_bridge() -> None:
    """Outside chronogem/bridge.py: no DLPack, and no round trip through numpy between a JAX array and a
    torch tensor (torch.from_numpy / torch.as_tensor / torch.tensor of np.asarray / np.array, or
    jnp.asarray / jax.device_put of a tensor's .numpy())."""
    to_torch = ("torch.from_numpy", "torch.as_tensor", "torch.tensor")
    to_jax = ("jnp.asarray", "jnp.array", "jax.numpy.asarray", "jax.device_put")
    found = []
    for module, path in MODULES.items():
        if module == "chronogem.bridge":
            continue
        source = open(path).read()
        if "dlpack" in source:
            found.append(f"{module}: dlpack")
        for call, name in _calls(_tree(path)):
            arg = ast.unparse(call.args[0]) if call.args else ""
            if name in to_torch and (arg.startswith("np.asarray(") or arg.startswith("np.array(")):
                found.append(f"{module}:{call.lineno}: {name}({arg[:40]})")
            if name in to_jax and ".numpy()" in arg:
                found.append(f"{module}:{call.lineno}: {name}({arg[:40]})")
    assert not found, found


def test_imports_sit_at_the_top_unless_heavy_and_optional() -> None:
    found = []
    for module, path in MODULES.items():
        tree = _tree(path)
        top = set(map(id, tree.body))
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)) and id(node) not in top:
                names = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
                if not all(any(n == lazy or n.startswith(lazy + ".") for lazy in LAZY_MODULES) for n in names):
                    found.append(f"{module}:{node.lineno}: {ast.unparse(node)}")
    # TYPE_CHECKING blocks and try/except ImportError at the top level are top-level statements' children:
    assert not found, "\n".join(found)


SCRIPT_FOLDERS = ("benchmarks", "studies")  # speed measurements; experiments and studies
SCRIPTS = sorted(os.path.join(ROOT, folder, f) for folder in SCRIPT_FOLDERS
                 for f in os.listdir(os.path.join(ROOT, folder)) if f.endswith(".py"))


TESTS = sorted(os.path.join(ROOT, "tests", f) for f in os.listdir(os.path.join(ROOT, "tests")) if f.endswith(".py"))


@pytest.mark.parametrize("path", sorted(MODULES.values()) + SCRIPTS + TESTS, ids=lambda p: os.path.relpath(p, ROOT))
def test_files_and_functions_hold_one_idea(path: str) -> None:
    """The size rules, over the packages, the scripts and the tests alike."""
    with open(path) as f:
        lines = f.read().count("\n")
    assert lines <= MAX_FILE_LINES, f"{path}: {lines} lines"
    long = [f"{n.name} ({n.end_lineno - n.lineno + 1} lines)" for n in ast.walk(_tree(path))
            if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)) and n.end_lineno - n.lineno + 1 > MAX_FUNCTION_LINES]
    assert not long, f"{path}: {long}"


def _defined(module: str) -> set[str]:
    """The names a project module's top level binds: functions, classes, assignments and imports."""
    names: set[str] = set()
    for node in _tree(MODULES[module]).body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            names |= {n.id for t in targets for n in ast.walk(t) if isinstance(n, ast.Name)}
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            names |= {(a.asname or a.name).split(".")[0] for a in node.names}
        elif isinstance(node, (ast.If, ast.Try)):  # TYPE_CHECKING blocks, optional imports
            names |= {(a.asname or a.name).split(".")[0] for n in ast.walk(node)
                      if isinstance(n, (ast.Import, ast.ImportFrom)) for a in n.names}
    return names


@pytest.mark.parametrize("path", SCRIPTS + sorted(MODULES.values()), ids=lambda p: os.path.relpath(p, ROOT))
def test_every_project_import_names_something_that_exists(path: str) -> None:
    """A name moved between modules leaves no stale ``from chronogem.x import name`` behind, in the packages
    or in the benchmark and study scripts (which no test runs end to end), wherever the import sits."""
    stale = []
    for node in ast.walk(_tree(path)):
        if isinstance(node, ast.ImportFrom) and not node.level and (node.module or "").split(".")[0] in PACKAGES:
            if node.module not in MODULES:
                stale.append(f"{node.lineno}: no module {node.module}")
                continue
            defined = _defined(node.module)
            stale += [f"{node.lineno}: {node.module} has no {a.name}" for a in node.names
                      if a.name != "*" and a.name not in defined and f"{node.module}.{a.name}" not in MODULES]
    assert not stale, f"{path}: {stale}"


def test_the_house_drawing_reads_imports_and_circles_as_written() -> None:
    """studies/house.py's graph on sources made up for the test: absolute, relative (from a module and from a
    package's __init__), lazy and package-level imports; its circles are the strongly connected sets."""
    from studies.house import circles

    modules = {"p", "p.a", "p.b", "p.q", "p.q.c"}
    source = "from p import a\nfrom . import b\nfrom .q import c\nimport p.q\ndef f():\n    from p import missing\n"
    assert module_imports("p/a.py", source, modules) == {"p.b", "p.q.c", "p.q", "p"}
    assert module_imports("p/q/__init__.py", "from . import c\nfrom .. import b\n", modules) == {"p.q.c", "p.b"}
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a", "e"}, "e": {"d"}, "f": set()}
    assert sorted(circles(graph)) == [["a", "b", "c"], ["d", "e"]]
