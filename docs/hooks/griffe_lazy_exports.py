"""Griffe extension: the lazily imported public names of ctr-jax's packages.

`ctr_jax/__init__.py` (and `ctr_jax/workspace/__init__.py`) import their public names
on first use (PEP 562): a module-level dict maps each name to where it lives, and a
module-level `__getattr__` imports it. Static analysis sees neither an import nor a
definition, so without this extension `::: ctr_jax.solve` could not be found and the
packages' pages would have no members. On loading the package, the extension reads
those dicts from the source (they are literals; nothing is imported or run) and adds
one alias per name, exactly as `from ._core.solve import solve` would.

Two forms of table are understood, in any module that defines `__getattr__`:

- `{"solve": ("._core.solve", "solve")}`: name -> (module, attribute), the module
  relative to the package when it starts with dots; attribute `None` is the module;
- `{"sample": "_sample"}`: name -> module, the attribute of the same name; a module
  without dots is looked up as a submodule of the package first.

Names a module already defines or imports are left alone, so the extension does
nothing once the names are imported eagerly, and entries whose target is not in the
package (a typo, a removed module) are skipped with a debug message.
"""

from __future__ import annotations

import ast
import logging
from typing import Any

import griffe

logger = logging.getLogger("griffe_lazy_exports")

PACKAGE = "ctr_jax"


def _tables(source: str) -> list[dict[str, Any]]:
    """The literal dicts at module level of a module that defines `__getattr__`."""
    tree = ast.parse(source)
    if not any(isinstance(n, ast.FunctionDef) and n.name == "__getattr__" for n in tree.body):
        return []
    tables = []
    for node in tree.body:
        value = node.value if isinstance(node, ast.Assign | ast.AnnAssign) else None
        if not isinstance(value, ast.Dict):
            continue
        try:
            table = ast.literal_eval(value)
        except ValueError:
            continue
        if table and all(isinstance(k, str) for k in table):
            tables.append(table)
    return tables


def _relative(module: str, package: str) -> str:
    level = len(module) - len(module.lstrip("."))
    base = package.split(".")
    if level > 1:
        base = base[: -(level - 1)]
    rest = module[level:]
    return ".".join(base + ([rest] if rest else []))


def _target(name: str, entry: Any, mod: griffe.Module, root: griffe.Module) -> str | None:
    if isinstance(entry, tuple) and len(entry) == 2 and isinstance(entry[0], str):
        module, attribute = entry
    elif isinstance(entry, str):
        module, attribute = entry, name
    else:
        return None
    is_package = mod.filepath is not None and mod.filepath.name == "__init__.py"
    package = mod.path if is_package else mod.parent.path
    if module.startswith("."):
        candidates = [_relative(module, package)]
    else:
        candidates = [f"{package}.{module}", module]
    for candidate in candidates:
        path = candidate if attribute is None else f"{candidate}.{attribute}"
        inner = path.removeprefix(root.path + ".")
        if path == root.path or inner == path:
            continue
        try:
            root[inner]
        except (KeyError, ValueError, griffe.AliasResolutionError, griffe.CyclicAliasError):
            continue
        return path
    return None


def _modules(mod: griffe.Module):
    yield mod
    for member in mod.members.values():
        if not member.is_alias and member.is_module:
            yield from _modules(member)


class LazyExports(griffe.Extension):
    """Add an alias for every entry of a module's lazy-import table."""

    def on_package(self, *, pkg: griffe.Module, **kwargs: Any) -> None:
        if pkg.name != PACKAGE:
            return
        for mod in _modules(pkg):
            filepath = mod.filepath
            if filepath is None or isinstance(filepath, list):
                continue
            for table in _tables(filepath.read_text(encoding="utf-8")):
                for name, entry in table.items():
                    if name in mod.members or not name.isidentifier():
                        continue
                    target = _target(name, entry, mod, pkg)
                    if target is None:
                        logger.debug("%s.%s: no target for %r", mod.path, name, entry)
                        continue
                    mod.set_member(name, griffe.Alias(name, target, parent=mod))

    # griffe 1.x calls this event by its old name.
    def on_package_loaded(self, *, pkg: griffe.Module, **kwargs: Any) -> None:
        self.on_package(pkg=pkg, **kwargs)
