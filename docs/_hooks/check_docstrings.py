"""MkDocs hook: every public function, class and method of the three packages has a docstring.

A missing docstring is logged as a warning, so `mkdocs build --strict` fails on it.
"""

from __future__ import annotations

import logging
from typing import Any

import griffe

log = logging.getLogger("mkdocs.hooks.check_docstrings")
PACKAGES = ("sim", "crazyflow_envs", "agents")


def _public(name: str) -> bool:
    return not name.startswith("_")


def missing_docstrings(package: str) -> list[str]:
    """Paths of public functions, classes and methods of `package` without a docstring."""
    root = griffe.load(package, search_paths=["."], resolve_aliases=False)
    missing: list[str] = []

    def visit(obj: griffe.Object) -> None:
        for name, member in obj.members.items():
            if member.is_alias or not _public(name):
                continue
            if member.is_module:
                visit(member)
            elif member.is_class or member.is_function:
                if not member.docstring or not member.docstring.value.strip():
                    missing.append(f"{member.relative_filepath}:{member.lineno} {member.path}")
                if member.is_class:
                    visit(member)

    visit(root)
    return missing


def on_pre_build(config: Any) -> None:  # noqa: ANN401, ARG001
    """Warn about every public object without a docstring."""
    for package in PACKAGES:
        for entry in missing_docstrings(package):
            log.warning(f"missing docstring: {entry}")
