"""MkDocs hooks of the documentation site (mkdocs.yml loads them).

A page may link to a page of results that the experiment behind it has not produced yet: docs/parity.md links
the parity runs' results, docs/parity/README.md, which is committed with those results. Until such a page
exists, a link to it is shown as its text, so that `mkdocs build --strict` still fails on every other broken
link. Once the page is there, the hook changes nothing; every other page's links are left as they are.
"""

from __future__ import annotations

import posixpath
import re
from typing import Any

# pages of results, relative to docs/, that other pages may link to before they exist
PENDING = ("parity/README.md",)


def unlink(markdown: str, target: str) -> str:
    """``[text](target)`` and ``[text](target#anchor)`` as ``text``."""
    return re.sub(r"\[([^\]]*)\]\(" + re.escape(target) + r"(#[^)]*)?\)", r"\1", markdown)


def on_page_markdown(markdown: str, *, page: Any, config: Any, files: Any) -> str:
    here = posixpath.dirname(page.file.src_uri)
    for target in PENDING:
        if files.get_file_from_path(target) is None:
            markdown = unlink(markdown, posixpath.relpath(target, here or "."))
    return markdown
