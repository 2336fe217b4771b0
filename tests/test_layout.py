"""The tree shows the architecture (issue 12): the numeric core imports nothing from the layers above it."""

import ast
from pathlib import Path

import pytest

APP = Path(__file__).resolve().parent.parent / "app"
NUMERIC = sorted((APP / "engine").rglob("*.py"))
FORBIDDEN = ("app.drivers", "app.store", "app.api", "app.view", "app.runtime", "app.cli", "app.client")
"""Layers above the numeric core: a module of app/engine may import none of them."""


def imported_modules(path: Path) -> set[str]:
    """Every module an `import` or `from ... import` of the file names (at any depth of the file)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
    return names


@pytest.mark.parametrize("path", NUMERIC, ids=lambda p: str(p.relative_to(APP)))
def test_numeric_core_imports_no_upper_layer(path):
    bad = sorted(m for m in imported_modules(path) if m.startswith(FORBIDDEN))
    assert not bad, f"{path.relative_to(APP)} imports {', '.join(bad)}"


def test_the_simulated_driver_needs_no_controller():
    """The rig is not the controller: the sim driver and the plant it wraps import nothing from control."""
    for path in (APP / "drivers" / "sim.py", *sorted((APP / "engine" / "plant").glob("*.py"))):
        assert not any(m.startswith("app.engine.control") for m in imported_modules(path)), path.name


def test_each_job_has_its_subpackage():
    """physiology, plant, control, protocols, execution: the step in a module of its own."""
    for package in ("physiology", "plant", "control", "protocols", "execution"):
        assert (APP / "engine" / package / "__init__.py").is_file()
    assert (APP / "engine" / "execution" / "step.py").is_file()
    shared = {p.name for p in (APP / "engine").glob("*.py")}
    assert shared <= {"__init__.py", "frames.py", "limits.py", "compiled.py"}, shared
