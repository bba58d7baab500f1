"""The layer contract of the source tree, checked by reading the source (AST), not by importing it.

- aamcore never imports Qt (PySide6, shiboken6, pyqtgraph);
- the algorithm packages (model, fitting, correspondence, mapping, transfer, io, annotation) never
  import aamcore.steps, aamcore.cli or aamcore.project;
- aamcore.steps and aamcore.project never import aamcore.cli;
- only aamcore.cli prints (print, sys.stdout, sys.stderr);
- no function-level imports of aamcore in aamcore.steps and aamcore.cli, and no renamed
  imports of library names (``from x import a as b``) in aamcore.steps;
- curator_gui reaches aamcore only by plain imports (no importlib, no getattr on a module,
  no import inside try/except);
- curator_gui.widgets never imports curator_gui.steps;
- nothing outside aamcore.project calls a private Project method;
- inside the split packages (mapping, transfer, io.landmarks) each module imports only the
  sibling modules below it (docs/ARCHITECTURE.md): no cycles, one direction.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
QT = ("PySide6", "shiboken6", "pyqtgraph")
ALGORITHMS = ("model", "fitting", "correspondence", "mapping", "transfer", "io", "annotation")


def modules(package: str):
    return sorted((ROOT / package).rglob("*.py"))


def imported(tree: ast.AST):
    """(module name, node) of every import in a tree (relative imports are resolved by the caller)."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, node
        elif isinstance(node, ast.ImportFrom) and node.module:
            yield ("." * node.level) + node.module, node


def package_of(path: Path) -> str:
    return ".".join(path.relative_to(ROOT).with_suffix("").parts)


def parse(path: Path) -> ast.AST:
    return ast.parse(path.read_text(encoding="utf-8"), str(path))


def test_the_tree_is_scanned():
    assert len(modules("aamcore")) > 40 and len(modules("curator_gui")) > 20


@pytest.mark.parametrize("path", modules("aamcore"), ids=package_of)
def test_aamcore_never_imports_qt(path):
    bad = [m for m, _ in imported(parse(path)) if m.split(".")[0] in QT]
    assert not bad, f"{package_of(path)} imports {bad}"


@pytest.mark.parametrize("path", [p for a in ALGORITHMS for p in modules(f"aamcore/{a}")], ids=package_of)
def test_algorithms_never_import_steps_cli_or_project(path):
    bad = [m for m, _ in imported(parse(path))
           if m.startswith(("aamcore.steps", "aamcore.cli", "aamcore.project")) or m.startswith(".")]
    assert not bad, f"{package_of(path)} imports {bad}"


@pytest.mark.parametrize("path", modules("aamcore/steps") + modules("aamcore/project"), ids=package_of)
def test_steps_and_project_never_import_the_cli(path):
    bad = [m for m, _ in imported(parse(path)) if m.startswith("aamcore.cli")]
    assert not bad, f"{package_of(path)} imports {bad}"


def _prints(tree: ast.AST) -> list:
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "print":
            found.append(f"print() at line {node.lineno}")
        if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id == "sys"
                and node.attr in ("stdout", "stderr")):
            found.append(f"sys.{node.attr} at line {node.lineno}")
    return found


@pytest.mark.parametrize("path", [p for p in modules("aamcore") if "cli" not in p.relative_to(ROOT).parts],
                         ids=package_of)
def test_only_the_cli_prints(path):
    assert not _prints(parse(path)), f"{package_of(path)}: {_prints(parse(path))}"


@pytest.mark.parametrize("path", modules("aamcore/steps") + modules("aamcore/cli"), ids=package_of)
def test_steps_and_cli_import_at_module_level_and_by_their_names(path):
    tree = parse(path)
    for fn in [n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef)]:
        inner = [m for m, _ in imported(fn) if m.startswith(("aamcore", "."))]
        assert not inner, f"{package_of(path)}.{fn.name} imports {inner} inside the function"
    renamed = [f"{n.module}.{a.name} as {a.asname}" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)
               and (n.module or "").startswith("aamcore") for a in n.names if a.asname]
    assert not renamed, f"{package_of(path)} renames imports: {renamed}"


@pytest.mark.parametrize("path", modules("curator_gui"), ids=package_of)
def test_the_gui_calls_aamcore_by_plain_imports(path):
    tree = parse(path)
    for node in ast.walk(tree):
        if isinstance(node, ast.Try):
            guarded = [m for stmt in node.body for m, _ in imported(stmt) if m.startswith("aamcore")]
            assert not guarded, f"{package_of(path)}: import of {guarded} inside try (line {node.lineno})"
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute | ast.Name):
            name = node.func.attr if isinstance(node.func, ast.Attribute) else node.func.id
            assert name not in ("import_module", "__import__"), f"{package_of(path)}: {name} at line {node.lineno}"
    for m, node in imported(tree):
        if m.startswith("aamcore") and isinstance(node, ast.ImportFrom):
            assert node.module.count(".") >= 1 or all(a.name == "__version__" for a in node.names), \
                f"{package_of(path)}: import from the aamcore package itself ({m})"


@pytest.mark.parametrize("path", modules("curator_gui/widgets") + modules("curator_gui/model"), ids=package_of)
def test_widgets_and_the_editor_model_never_import_the_steps(path):
    bad = [m for m, _ in imported(parse(path)) if m.startswith("curator_gui.steps")]
    assert not bad, f"{package_of(path)} imports {bad}"


@pytest.mark.parametrize("path", modules("aamcore") + modules("curator_gui"), ids=package_of)
def test_no_private_project_calls_from_outside_the_project(path):
    if "project" in path.relative_to(ROOT).parts[:2]:
        return
    text = path.read_text(encoding="utf-8")
    assert "project._" not in text and ".project._" not in text, f"{package_of(path)} calls a private Project method"


#: Sibling modules each module of a split package may import (anywhere in the module).
SIBLINGS = {
    "aamcore.mapping": {
        "__init__": {"gp", "linear", "theobald"},  # importing them registers their methods
        "base": set(),
        "linear": {"base"},
        "theobald": {"base"},
        "gp": {"base"},
        "evaluation": {"base", "gp"},
    },
    "aamcore.transfer": {
        "__init__": set(),
        "pose": set(),
        "composite": set(),
        "dynamics": set(),
        "blending": {"composite"},
        "synthesis": {"pose", "composite", "blending"},
        "render": {"synthesis"},
    },
    "aamcore.io.landmarks": {
        "__init__": set(),
        "validation": set(),
        "plausibility": set(),  # a face check on points already read (import-landmarks)
        **{fmt: {"validation"} for fmt in ("pts", "ljson", "dlib_xml", "track_json", "csv", "coco")},
        "formats": {"validation", "pts", "ljson", "dlib_xml", "track_json", "csv", "coco"},
    },
}


def _siblings_imported(tree: ast.AST, package: str) -> set:
    """The modules of ``package`` a module imports (``from package import mod`` included)."""
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        else:
            continue
        for name in names:
            if name.startswith(package + ".") and name.count(".") == package.count(".") + 1:
                found.add(name.rsplit(".", 1)[1])
    return found


@pytest.mark.parametrize("package", sorted(SIBLINGS))
def test_split_packages_import_their_modules_in_one_direction(package):
    folder = ROOT.joinpath(*package.split("."))
    on_disk = {p.stem for p in folder.glob("*.py")}
    assert on_disk == set(SIBLINGS[package]), f"{package}: modules {sorted(on_disk)} vs the contract"
    for name, allowed in SIBLINGS[package].items():
        got = _siblings_imported(parse(folder / f"{name}.py"), package) - {name}
        assert got <= allowed, f"{package}.{name} imports {sorted(got - allowed)} (allowed: {sorted(allowed)})"
