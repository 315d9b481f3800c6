"""The layer contract: pipeline/ imports no Qt, pyqtgraph or pyvista; widgets/ never imports app.

Checked twice: statically, by walking the AST of every module, and dynamically, by importing
every ``pipeline`` submodule in a fresh interpreter and looking at ``sys.modules``.
"""
from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
GUI_MODULES = ("PySide6", "PySide2", "PyQt5", "PyQt6", "shiboken6", "shiboken2", "qtpy",
               "pyqtgraph", "pyvista", "pyvistaqt", "vtk", "vtkmodules")
PIPELINE_FORBIDDEN = GUI_MODULES + ("app", "widgets")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imported_modules(path: Path) -> set[str]:
    """Absolute names of every module that ``path`` imports, relative imports resolved."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    package = _module_name(path).split(".")
    if path.name != "__init__.py":
        package = package[:-1]
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            names.add(module)
            names.update(f"{module}.{alias.name}" for alias in node.names)
        elif isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", "")) \
                in ("import_module", "__import__") and node.args \
                and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str):
            names.add(node.args[0].value)
    return names


def offending(names: set[str], forbidden: tuple[str, ...]) -> list[str]:
    return sorted(n for n in names if n.split(".")[0] in forbidden)


def _sources(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


def test_ast_checker_on_a_package_layout(tmp_path, monkeypatch):
    """Relative and dynamic imports resolve to absolute names."""
    package = tmp_path / "pipeline" / "sub"
    package.mkdir(parents=True)
    (tmp_path / "pipeline" / "__init__.py").write_text("")
    (package / "__init__.py").write_text("")
    module = package / "mod.py"
    module.write_text("from . import sibling\nfrom ..other import thing\n"
                      "from PySide6 import QtCore\nimport importlib\n"
                      "importlib.import_module('pyvista')\nimport numpy\n", encoding="utf-8")
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    names = imported_modules(module)
    assert {"pipeline.sub.sibling", "pipeline.other.thing", "numpy"} <= names
    assert offending(names, GUI_MODULES) == ["PySide6", "PySide6.QtCore", "pyvista"]


@pytest.mark.parametrize("path", _sources("pipeline"), ids=lambda p: str(p.relative_to(ROOT)))
def test_pipeline_module_imports_no_gui(path):
    assert offending(imported_modules(path), PIPELINE_FORBIDDEN) == []


@pytest.mark.parametrize("path", _sources("widgets"), ids=lambda p: str(p.relative_to(ROOT)))
def test_widgets_never_import_app(path):
    assert offending(imported_modules(path), ("app",)) == []


def _loaded_after_importing_pipeline(extra: str = "") -> dict:
    """Import every ``pipeline`` submodule (then ``extra``) in a fresh interpreter."""
    script = (
        "import importlib, json, pkgutil, sys\n"
        "import pipeline\n"
        "names = [m.name for m in pkgutil.walk_packages(pipeline.__path__, 'pipeline.')]\n"
        "for name in names:\n"
        "    importlib.import_module(name)\n"
        f"{extra}\n"
        f"forbidden = {PIPELINE_FORBIDDEN!r}\n"
        "loaded = sorted(m for m in sys.modules if m.split('.')[0] in forbidden)\n"
        "print(json.dumps({'imported': names, 'loaded': loaded}))\n")
    done = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_importing_every_pipeline_module_loads_no_gui():
    report = _loaded_after_importing_pipeline()
    assert "pipeline.core.errors" in report["imported"]
    assert report["loaded"] == []


def test_the_import_check_sees_a_gui_module():
    """The dynamic check is able to fail: importing QtCore after pipeline shows up."""
    report = _loaded_after_importing_pipeline("import PySide6.QtCore")
    assert "PySide6.QtCore" in report["loaded"]
