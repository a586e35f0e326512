"""The package's imports follow the data flow: no import cycles, and no module imports a layer above its own.

Layers, lowest first (a module may import its own layer and the ones below it, never one above)::

    errors, io, geometry, pretrained  <  mocap  <  humanoid  <  data  <  video  <  features  <  sim  <  rl  <  models
    <  infer  <  stream  <  eval  <  viz  <  pipelines  <  cli (and __main__)

Notes on the order:

* ``video`` sits below ``features``: flow and ψ are computed from rendered video, never the reverse; the
  contact sheet, which shows the flow, is a display tool in ``viz``.
* ``humanoid`` sits above ``mocap``: the humanoid is built from a mocap skeleton, and retargeting (which needs
  both) is ``humanoid/retarget.py``.
* ``data`` holds the splits and protocols (``data/protocols.py``), so training never imports ``eval``.
* ``stream`` sits after ``infer`` (it shares its per-frame step) and below ``eval``, whose streaming rows run
  its look-ahead context; the live viewer is ``viz``'s, connected to a stream by ``pipelines``.
* The package root ``egopose`` (``__init__``: the GL default, ``__version__``, the Gymnasium ids as
  entry-point strings) imports nothing of the package and may be imported from anywhere.
* ``pretrained`` is the shipped models (package data) and ``pretrained_dir``: it imports nothing.
* :data:`CONTRACTS` are boundary contracts — data types and protocols only, importing nothing of the package —
  that lower layers implement: ``infer/forecast.py`` (ForecastInput, ForecastOutput, PoseForecaster) is
  implemented by ``models`` (the control forecaster and the kinematic baselines) and used by ``infer`` and above.
  They may be imported from any layer.

Every import counts, also those inside functions (a lazy import is still a dependency).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "egopose"
LAYERS = (("errors", "io", "geometry", "pretrained"), ("mocap",), ("humanoid",), ("data",), ("video",), ("features",), ("sim",),
          ("rl",), ("models",), ("infer",), ("stream",), ("eval",), ("viz",), ("pipelines",), ("cli", "__main__"))
RANK = {name: i for i, names in enumerate(LAYERS) for name in names}
#: Contract modules (see the docstring): importable from every layer, so they must import nothing of the package.
CONTRACTS = ("egopose.infer.forecast",)


def module_name(path: Path, root: Path = PACKAGE) -> str:
    parts = ("egopose",) + path.relative_to(root).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules(root: Path = PACKAGE) -> dict[str, Path]:
    return {module_name(p, root): p for p in sorted(root.rglob("*.py"))}


def imports_of(path: Path, name: str, known: set[str]) -> set[str]:
    """The egopose modules ``path`` (module ``name``) imports: ``from a.b import c`` counts as ``a.b.c`` when
    that is a module, else as ``a.b``; relative imports are resolved."""
    is_pkg = path.name == "__init__.py"
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                pkg = name.split(".") if is_pkg else name.split(".")[:-1]
                pkg = pkg[:len(pkg) - node.level + 1]
                base = ".".join(pkg + ([base] if base else []))
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
        else:
            continue
        for t in targets:
            if t == "egopose" or t.startswith("egopose."):
                while t not in known and "." in t:  # ``import egopose.x.y`` of a name inside a module
                    t = t.rsplit(".", 1)[0]
                if t != name:
                    out.add(t)
    return out


def graph(root: Path = PACKAGE) -> dict[str, set[str]]:
    mods = modules(root)
    known = set(mods)
    return {name: imports_of(path, name, known) for name, path in mods.items()}


def layer(module: str) -> int | None:
    """Rank of a module's layer; ``None`` for the package root (importable from anywhere)."""
    parts = module.split(".")
    if len(parts) == 1:
        return None
    return RANK[parts[1]]


def against_the_flow(g: dict[str, set[str]]) -> list[str]:
    bad = []
    for mod, deps in sorted(g.items()):
        for dep in sorted(deps):
            lm, ld = layer(mod), layer(dep)
            if lm is None and ld is not None:
                bad.append(f"{mod} (the package root) imports {dep}")
            elif ld is not None and ld > lm and dep not in CONTRACTS:
                bad.append(f"{mod} (layer {LAYERS[lm][0]}) imports {dep} (layer {LAYERS[ld][0]}, higher)")
    return bad


def cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan), each a cycle of imports."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(g.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(g):
        if v not in index:
            visit(v)
    return out


def test_every_module_has_a_layer():
    unknown = sorted({m.split(".")[1] for m in modules() if "." in m} - set(RANK))
    assert not unknown, f"add these to LAYERS (with a reason in the docstring): {unknown}"


def test_no_import_cycles():
    assert cycles(graph()) == []


def test_no_import_against_the_flow():
    assert against_the_flow(graph()) == []


def test_contracts_import_nothing_of_the_package():
    g = graph()
    for c in CONTRACTS:
        assert c in g and g[c] == set(), f"{c} is a contract: it may import nothing of egopose, imports {g.get(c)}"


def test_the_checks_catch_what_they_are_for(tmp_path):
    """A copy of the package with ``import egopose.eval`` inside ``rl/`` and a cycle fails both checks."""
    import shutil

    root = tmp_path / "egopose"
    shutil.copytree(PACKAGE, root, ignore=shutil.ignore_patterns("__pycache__", "assets"))
    g = graph(root)
    assert against_the_flow(g) == [] and cycles(g) == []
    with (root / "rl" / "tracking.py").open("a") as f:
        f.write("\n\ndef _late():\n    import egopose.eval.metrics  # noqa: F401\n")
    (root / "mocap" / "loop_a.py").write_text("from egopose.mocap import loop_b  # noqa: F401\n")
    (root / "mocap" / "loop_b.py").write_text("from . import loop_a  # noqa: F401\n")
    g = graph(root)
    assert against_the_flow(g) == ["egopose.rl.tracking (layer rl) imports egopose.eval.metrics (layer eval, higher)"]
    assert cycles(g) == [["egopose.mocap.loop_a", "egopose.mocap.loop_b"]]


@pytest.mark.parametrize("line", ["import egopose.eval", "from egopose.eval import experiments",
                                  "from egopose import eval as ev"])
def test_any_spelling_of_an_upward_import_is_caught(tmp_path, line):
    root = tmp_path / "egopose"
    for d in ("rl", "eval"):
        (root / d).mkdir(parents=True)
        (root / d / "__init__.py").write_text("")
    (root / "__init__.py").write_text("")
    (root / "eval" / "experiments.py").write_text("")
    (root / "rl" / "trainer.py").write_text(line + "\n")
    assert against_the_flow(graph(root)), line


def undocumented(path: Path) -> list[str]:
    """Public functions, classes and methods (properties included) of a module without a docstring."""
    missing = []

    def walk(nodes, prefix=""):
        for n in nodes:
            if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)) and not n.name.startswith("_"):
                if ast.get_docstring(n) is None:
                    missing.append(prefix + n.name)
                if isinstance(n, ast.ClassDef):
                    walk(n.body, f"{prefix}{n.name}.")

    walk(ast.parse(path.read_text()).body)
    return missing


@pytest.mark.parametrize("module", ["humanoid/model.py", "rl/pool.py", "rl/checkpoint.py", "pipelines/common.py",
                                    "pipelines/data.py", "pipelines/train.py", "pipelines/estimate.py",
                                    "pipelines/stream.py", "infer/stepper.py", "stream/context.py", "stream/sources.py",
                                    "stream/forecast.py", "stream/estimator.py", "stream/output.py", "stream/onnx.py",
                                    "viz/viewer.py"])
def test_public_api_has_docstrings(module):
    assert undocumented(PACKAGE / module) == []


def test_undocumented_finds_a_missing_docstring(tmp_path):
    f = tmp_path / "m.py"
    f.write_text('"""Module."""\n\n\ndef f():\n    """Doc."""\n\n\nclass C:\n    """Doc."""\n\n'
                 "    @property\n    def p(self):\n        return 1\n\n    def _private(self):\n        pass\n")
    assert undocumented(f) == ["C.p"]
