"""The architecture as tests: import contracts, no cycles, no private names across modules, no
re-exports, imports at module top unless a comment says why.

Each check is a function of a source tree, run on facelab and on a small tree made to break it,
so every test shows that its check fails when it should. The import contracts are those of
``[tool.importlinter]`` in pyproject.toml (docs/architecture.md draws them).
"""
from __future__ import annotations

import ast
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import grimp
import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("pipeline", "app", "widgets")
FIRST_PARTY = ("pipeline", "app", "widgets", "resources", "tests", "benchmarks", "tools")
SOURCE_DIRS = ("pipeline", "app", "widgets", "resources", "tests", "benchmarks", "tools")


def write_tree(root: Path, files: dict[str, str]) -> Path:
    for name, text in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(text))
    return root


def python_files(root: Path, dirs=SOURCE_DIRS) -> list[Path]:
    return sorted(p for d in dirs for p in (root / d).glob("**/*.py"))


# ------------------------------------------------------------------------- import contracts
def lint_imports(root: Path, config: Path) -> subprocess.CompletedProcess:
    exe = Path(sys.executable).with_name("lint-imports")
    command = [str(exe)] if exe.exists() else [sys.executable, "-m", "importlinter.cli"]
    return subprocess.run([*command, str(config), "--no-cache"], cwd=root,
                          capture_output=True, text=True, timeout=300,
                          env={"PYTHONPATH": str(root), "PATH": "/usr/bin:/bin"})


def test_import_contracts_are_kept():
    result = lint_imports(ROOT, ROOT / "pyproject.toml")
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-2000:]
    assert "0 broken" in result.stdout


def test_import_contracts_catch_a_stage_that_imports_its_sibling(tmp_path):
    """The same contracts on a copy of facelab's package layout in which tracking imports speech
    and core imports a stage: lint-imports must fail and name both."""
    files = {"resources/__init__.py": "", "widgets/__init__.py": "", "app/__init__.py": "",
             "pipeline/__init__.py": ""}
    for stage in ("core", "formats", "capture", "tracking", "speech", "codebook", "evaluation",
                  "mpeg4", "live", "study", "demo"):
        files[f"pipeline/{stage}/__init__.py"] = ""
    files["pipeline/tracking/labeling.py"] = "from pipeline.speech import g2p\n"
    files["pipeline/speech/g2p.py"] = ""
    files["pipeline/core/errors.py"] = "def f():\n    from pipeline.study import workflow\n"
    files["pipeline/study/workflow.py"] = ""
    files["pipeline/demo/build.py"] = ""
    files["app/commands/__init__.py"] = ""
    files["app/commands/demo.py"] = "from pipeline.demo import build\n"
    root = write_tree(tmp_path, files)
    shutil.copy(ROOT / "pyproject.toml", root / "pyproject.toml")
    result = lint_imports(root, root / "pyproject.toml")
    assert result.returncode == 1, result.stdout
    assert "pipeline.tracking.labeling -> pipeline.speech.g2p" in result.stdout
    assert "pipeline.core.errors -> pipeline.study.workflow" in result.stdout


# ------------------------------------------------------------------------------ no cycles
def import_cycles(root: Path, packages=PACKAGES) -> list[list[str]]:
    """Groups of modules that import each other, directly or not, counting imports inside
    functions and under TYPE_CHECKING (strongly connected components of grimp's graph)."""
    sys.path.insert(0, str(root))
    try:
        graph = grimp.build_graph(*packages, cache_dir=None)
    finally:
        sys.path.remove(str(root))
    modules = sorted(graph.modules)
    index = {m: i for i, m in enumerate(modules)}
    rows, cols = [], []
    for m in modules:
        for target in graph.find_modules_directly_imported_by(m):
            if target in index:
                rows.append(index[m])
                cols.append(index[target])
    matrix = csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(len(modules),) * 2)
    _, labels = connected_components(matrix, directed=True, connection="strong")
    groups: dict[int, list[str]] = {}
    for m, label in zip(modules, labels):
        groups.setdefault(int(label), []).append(m)
    return [sorted(g) for g in groups.values() if len(g) > 1]


def test_no_import_cycles():
    assert import_cycles(ROOT) == []


def test_cycle_check_sees_an_import_inside_a_function(tmp_path):
    root = write_tree(tmp_path, {
        "loopy/__init__.py": "",
        "loopy/a.py": "from loopy import b\n",
        "loopy/b.py": "def late():\n    from loopy.c import thing\n",
        "loopy/c.py": "import loopy.a\nthing = 1\n",
        "loopy/d.py": "import loopy.a\n",
    })
    assert import_cycles(root, ("loopy",)) == [["loopy.a", "loopy.b", "loopy.c"]]


# -------------------------------------------------------------- private names, re-exports
def private_imports(root: Path) -> list[str]:
    """``from first_party.module import _name`` anywhere in the tree."""
    found = []
    for path in python_files(root):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.module and not node.level \
                    and node.module.split(".")[0] in FIRST_PARTY:
                for alias in node.names:
                    if alias.name.startswith("_") and not alias.name.startswith("__"):
                        found.append(f"{path.relative_to(root)}:{node.lineno}: {alias.name} "
                                     f"from {node.module}")
    return found


def test_no_private_names_imported_across_modules():
    assert private_imports(ROOT) == []


def test_private_import_check_fails_on_one(tmp_path):
    root = write_tree(tmp_path, {"pipeline/x.py": "def _secret():\n    pass\n",
                                 "app/y.py": "def f():\n    from pipeline.x import _secret\n"})
    assert private_imports(root) == ["app/y.py:2: _secret from pipeline.x"]


def defined_names(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            names.add(node.id)
    return names


def borrowed_imports(root: Path) -> list[str]:
    """``from first_party.module import name`` where ``module`` does not define ``name`` itself
    but imports it (a re-export: the name has two homes)."""
    found = []
    for path in python_files(root):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if not (isinstance(node, ast.ImportFrom) and node.module and not node.level
                    and node.module.split(".")[0] in FIRST_PARTY[:4]):
                continue
            base = root / node.module.replace(".", "/")
            source = base.with_suffix(".py") if base.with_suffix(".py").is_file() else base / "__init__.py"
            if not source.is_file():
                continue
            names = defined_names(source)
            for alias in node.names:
                submodule = base / alias.name
                if alias.name in names or alias.name == "__version__" or submodule.is_dir() \
                        or submodule.with_suffix(".py").is_file():
                    continue
                found.append(f"{path.relative_to(root)}:{node.lineno}: {alias.name} is not "
                             f"defined in {node.module}")
    return found


def test_no_re_exports():
    assert borrowed_imports(ROOT) == []


def test_re_export_check_fails_on_one(tmp_path):
    root = write_tree(tmp_path, {"pipeline/__init__.py": "", "pipeline/a.py": "def f():\n    pass\n",
                                 "pipeline/b.py": "from pipeline.a import f\n",
                                 "app/c.py": "from pipeline.b import f\nfrom pipeline.a import f\n"})
    assert borrowed_imports(root) == ["app/c.py:1: f is not defined in pipeline.b"]


# ---------------------------------------------------------------------- imports at the top
def deferred_imports(root: Path, dirs=PACKAGES) -> list[str]:
    """Imports inside a function body without a comment on their line saying why."""
    found = []
    for path in python_files(root, dirs):
        text = path.read_text(encoding="utf-8")
        lines = text.splitlines()
        for node in ast.walk(ast.parse(text)):
            if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            for inner in ast.walk(node):
                if isinstance(inner, (ast.Import, ast.ImportFrom)) \
                        and not any("#" in line for line in lines[inner.lineno - 1:inner.end_lineno]):
                    found.append(f"{path.relative_to(root)}:{inner.lineno}")
    return sorted(set(found))


def test_imports_inside_functions_say_why():
    assert deferred_imports(ROOT) == []


def test_deferred_import_check_fails_on_one(tmp_path):
    root = write_tree(tmp_path, {"pipeline/a.py": (
        "def f():\n    import json\n    import sounddevice  # deferred: optional, needs PortAudio\n")})
    assert deferred_imports(root) == ["pipeline/a.py:2"]


def test_every_module_is_inside_a_stage_package():
    """pipeline/ holds only stage packages (and its __init__); each says what it consumes and
    produces."""
    loose = sorted(p.name for p in (ROOT / "pipeline").glob("*.py") if p.name != "__init__.py")
    assert loose == []
    stages = sorted(p for p in (ROOT / "pipeline").iterdir() if p.is_dir() and p.name != "__pycache__")
    assert len(stages) == 11
    for folder in stages:
        doc = ast.get_docstring(ast.parse((folder / "__init__.py").read_text(encoding="utf-8"))) or ""
        assert "Consumes" in doc, folder
        assert "produces" in doc, folder
