"""The documentation site builds without warnings, and the examples it includes run."""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
SNIPPET = re.compile(r'^\s*--8<--\s+"([^"]+)"', re.MULTILINE)


def load_example(name: str):
    spec = importlib.util.spec_from_file_location(f"docs_example_{name}", ROOT / "examples" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.integration
@pytest.mark.skipif(importlib.util.find_spec("mkdocs") is None, reason="needs the docs extra")
def test_site_builds_strictly(tmp_path):
    mkdocs = [sys.executable, "-m", "mkdocs"]
    out = subprocess.run(
        [*mkdocs, "build", "--strict", "--site-dir", str(tmp_path / "site")],
        cwd=ROOT,
        env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert "WARNING -" not in out.stderr, out.stderr
    assert (tmp_path / "site" / "tasks" / "reach_pos" / "index.html").exists()


def _readme_block(heading: str) -> str:
    """The first Python code block after `heading` in README.md."""
    text = (ROOT / "README.md").read_text().split(f"\n{heading}\n", 1)[1]
    return re.search(r"```python\n(.*?)```", text, re.DOTALL).group(1)


@pytest.mark.integration
def test_readme_simulator_snippet_hovers(capsys):
    namespace: dict = {}
    exec(compile(_readme_block("## The simulator"), "README.md", "exec"), namespace)  # noqa: S102
    z = np.asarray(namespace["sim"].data.states.pos[:, 0, 2])
    assert np.all(np.abs(z - 0.5) < 0.05), z  # the command is a hover at 0.5 m
    assert "[[" in capsys.readouterr().out  # it prints the positions


@pytest.mark.unit
def test_included_files_exist():
    pages = list(DOCS.rglob("*.md"))
    included = {m for page in pages for m in SNIPPET.findall(page.read_text())}
    assert included, "the pages include the examples rather than copying them"
    missing = sorted(p for p in included if not (ROOT / p).is_file())
    assert not missing, missing
    examples = {str(p.relative_to(ROOT)) for p in (ROOT / "examples").rglob("*.py")}
    assert not examples - included, f"examples not shown in the docs: {sorted(examples - included)}"


@pytest.mark.unit
def test_no_placeholders():
    for page in DOCS.rglob("*.md"):
        text = page.read_text().lower()
        for word in ("todo", "coming soon", "tbd", "lorem"):
            assert word not in text, f"{page.relative_to(ROOT)} contains {word!r}"


@pytest.mark.integration
def test_rollout_example_hover_beats_random():
    results = load_example("rollout").main(num_envs=4, steps=60)
    assert results["hover"] > results["random"]


@pytest.mark.integration
def test_custom_stage_example_wind_pushes_downwind():
    pos = load_example("custom_stage").main(duration=3.0, n_worlds=2)
    assert np.all(np.isfinite(pos))
    assert np.all(pos[:, 0] > 0.0)  # the wind blows along +x


@pytest.mark.integration
def test_swarm_example_slot_policy_beats_zero():
    results = load_example("swarm").main(n_drones=4)
    assert results["slot"] > results["zero"]


@pytest.mark.unit
@pytest.mark.skipif(importlib.util.find_spec("griffe") is None, reason="needs the docs extra")
def test_every_public_object_has_a_docstring():
    sys.path.insert(0, str(DOCS / "_hooks"))
    try:
        from check_docstrings import PACKAGES, missing_docstrings
    finally:
        sys.path.pop(0)
    missing = [entry for package in PACKAGES for entry in missing_docstrings(package)]
    assert not missing, missing


@pytest.mark.unit
@pytest.mark.skipif(importlib.util.find_spec("griffe") is None, reason="needs the docs extra")
def test_trailing_comments_become_field_docs():
    sys.path.insert(0, str(DOCS / "_hooks"))
    try:
        from griffe_comments import trailing_comment
    finally:
        sys.path.pop(0)
    assert trailing_comment("    pos: jax.Array  # (W, D, 3) world frame [m]") == "(W, D, 3) world frame [m]"
    assert trailing_comment('NAME = "a # b"') is None
    assert trailing_comment("x = 1  # noqa: E501") is None
    assert trailing_comment("def f(  # fmt: skip") is None


@pytest.mark.unit
def test_include_section_stops_at_the_next_heading_of_its_level():
    sys.path.insert(0, str(DOCS / "_hooks"))
    try:
        from include_section import extract_section
    finally:
        sys.path.pop(0)
    text = "# T\n\n## A\n\nrow 1\n\n### A.1\n\n```\n## not a heading\n```\n\n## B\n\nother\n"
    assert extract_section(text, "## A") == "row 1\n\n### A.1\n\n```\n## not a heading\n```"
    assert extract_section(text, "## B") == "other"
    assert extract_section(text, "## C") is None
