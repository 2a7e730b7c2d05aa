"""Griffe extension: a trailing comment on an attribute without a docstring becomes its docstring.

The data classes document each field with a shape-and-unit comment on the same line
(`pos: jax.Array  # (W, D, 3) world frame [m]`); this puts those comments into the API reference.
"""

from __future__ import annotations

import io
import tokenize
from typing import Any

import griffe

#: Tool directives that are not documentation.
_DIRECTIVES = ("noqa", "fmt:", "type:", "pragma", "pyright:", "ty:")


def trailing_comment(line: str) -> str | None:
    """The comment at the end of one line of source, or None (tool directives do not count)."""
    try:
        tokens = list(tokenize.generate_tokens(io.StringIO(line).readline))
    except (tokenize.TokenError, SyntaxError, IndentationError):
        return None
    comments = [t.string.lstrip("#").strip() for t in tokens if t.type == tokenize.COMMENT]
    if not comments or not comments[-1] or comments[-1].startswith(_DIRECTIVES):
        return None
    return comments[-1]


class TrailingComments(griffe.Extension):
    """Use an attribute's same-line comment as its docstring."""

    def on_attribute_instance(self, *, node: Any, attr: griffe.Attribute, agent: Any, **kwargs: Any) -> None:  # noqa: ANN401, ARG002
        """Attach the comment of the attribute's first source line."""
        if attr.docstring is not None or attr.lineno is None:
            return
        try:
            line = attr.lines_collection[attr.filepath][attr.lineno - 1]
        except (KeyError, IndexError, TypeError):
            return
        comment = trailing_comment(line)
        if comment:
            attr.docstring = griffe.Docstring(comment, lineno=attr.lineno, endlineno=attr.lineno, parent=attr)
