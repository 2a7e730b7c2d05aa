"""MkDocs hook: include one section of a repository file, by its heading, into a page.

    <!-- include-section BENCHMARKS.md "## Recipes" -->

is replaced by the lines from that heading (exclusive) to the next heading of the same or a higher
level, so a page can show one table of a file that grows in other sections. A missing file or
heading is a warning, so `mkdocs build --strict` fails instead of showing an empty section.
Links into `docs/` (written relative to the repository root, as GitHub shows the file) are made
relative to the docs folder, where the page lives.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path
from typing import Any

log = logging.getLogger("mkdocs.hooks.include_section")
DIRECTIVE = re.compile(r'^<!-- include-section (\S+) "(#+ [^"]+)" -->$', re.MULTILINE)


def extract_section(text: str, heading: str) -> str | None:
    """The body of the section that starts at the line `heading` (prefix match), or None."""
    level = len(heading) - len(heading.lstrip("#"))
    lines = text.splitlines()
    starts = [i for i, line in enumerate(lines) if line.startswith(heading)]
    if not starts:
        return None
    body = []
    in_code = False
    for line in lines[starts[0] + 1 :]:
        if line.startswith("```"):
            in_code = not in_code
        hashes = len(line) - len(line.lstrip("#"))
        if not in_code and 0 < hashes <= level and line[hashes : hashes + 1] == " ":
            break
        body.append(line)
    return "\n".join(body).strip("\n")


def on_page_markdown(markdown: str, page: Any, config: Any, files: Any) -> str:  # noqa: ANN401, ARG001
    """Replace every include-section directive of the page."""
    root = Path(config["config_file_path"]).parent

    def replace(match: re.Match) -> str:
        path, heading = root / match.group(1), match.group(2)
        if not path.is_file():
            log.warning(f"{page.file.src_path}: include-section: {match.group(1)} does not exist")
            return ""
        section = extract_section(path.read_text(), heading)
        if section is None:
            log.warning(f"{page.file.src_path}: include-section: no heading {heading!r} in {match.group(1)}")
            return ""
        return section.replace("](docs/", "](")

    return DIRECTIVE.sub(replace, markdown)
