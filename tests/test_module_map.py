"""README's map of the package names every module of safe_envs.control (chapter 5's in its
sub-package) and every top-level package, and nothing that is not there."""

from __future__ import annotations

import importlib
import pkgutil
import re
from pathlib import Path

import safe_envs

README = Path(__file__).resolve().parents[1] / "README.md"


def mapped_modules() -> set[str]:
    """The modules named in the first column of the map's rows. ``.name`` is relative to
    the row's first module: to it where that is a package, else to its parent."""
    text = README.read_text().split("## Map of the package", 1)[1].split("\n## ", 1)[0]
    names: set[str] = set()
    for line in text.splitlines():
        if not line.startswith("| `safe_envs"):
            continue
        cell = line.split("|")[1]
        items = re.findall(r"`([.\w]+)`", cell)
        first = items[0]
        is_package = hasattr(importlib.import_module(first), "__path__")
        base = first if is_package else first.rsplit(".", 1)[0]
        names.update(base + item if item.startswith(".") else item for item in items)
    return names


def control_modules() -> set[str]:
    import safe_envs.control as control

    found = set()
    for info in pkgutil.walk_packages(control.__path__, "safe_envs.control."):
        if not info.name.rsplit(".", 1)[1].startswith("_"):
            found.add(info.name)
    return found


def test_every_control_module_is_in_the_map():
    missing = control_modules() - mapped_modules()
    assert not missing, f"README's map leaves out {sorted(missing)}"


def test_every_top_level_package_is_in_the_map():
    top = {
        f"safe_envs.{info.name}"
        for info in pkgutil.iter_modules(safe_envs.__path__)
        if not info.name.startswith("_") and info.ispkg
    }
    mapped = mapped_modules()
    missing = {p for p in top if not any(m == p or m.startswith(p + ".") for m in mapped)}
    assert not missing, f"README's map leaves out {sorted(missing)}"


def test_every_mapped_module_exists():
    for name in sorted(mapped_modules()):
        importlib.import_module(name)
