"""The packages form layers that import only downward: every `import gdn_…` of every module
(at the top or inside a function: a lazy import still depends on its target) names a package of
a lower layer or the module's own package."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]

# package → (folder, layer); a package may import its own modules and those of lower layers.
LAYERS: dict[str, tuple[str, int]] = {
    "gdn_core": ("core", 0),
    "gdn_inference": ("service", 1),
    "gdn_service": ("service", 2),
    "gdn_sim": ("sim", 2),
    "gdn_data": ("model_export", 3),
    "gdn_train": ("model_export", 4),
    "gdn_client": ("client", 4),
    "gdn_cli": ("cli", 5),
}


def imported_packages(source: str) -> set[str]:
    """The top-level names of every module `source` imports, anywhere in it."""
    names = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


def upward_imports(package: str) -> list[str]:
    """`module imports package` for each import of `package`'s modules that is not downward."""
    folder, layer = LAYERS[package]
    found = []
    for path in sorted((REPO / folder / package).rglob("*.py")):
        for name in sorted(imported_packages(path.read_text()) & set(LAYERS) - {package}):
            if LAYERS[name][1] >= layer:
                found.append(f"{path.relative_to(REPO)} imports {name}")
    return found


@pytest.mark.parametrize("package", sorted(LAYERS))
def test_packages_import_only_lower_layers(package):
    assert (REPO / LAYERS[package][0] / package / "__init__.py").is_file()
    assert upward_imports(package) == []


def test_every_package_has_a_layer():
    """A new gdn_* package must be placed in LAYERS, or this test would not look at it."""
    on_disk = {p.parent.name for p in REPO.glob("*/gdn_*/__init__.py")}
    assert on_disk == set(LAYERS)


def test_the_walk_sees_lazy_and_relative_forms():
    source = "def f():\n    from gdn_train import cli\n    import gdn_client.sdk\nfrom . import x\n"
    assert imported_packages(source) == {"gdn_train", "gdn_client"}
