"""Sphinx configuration of the granular-bif documentation (`make docs`).

The source folder is docs/ (so that the Markdown pages there are documents of the site, with
their links and figures as they are); this folder holds the configuration and the pages that
exist only on the site: the index, the tutorial, the how-to on one's own problem, MPI, the API.
"""
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))  # the checkout's packages, also where the venv has no editable install

project = "granular-bif"
author = "granular-bif"
copyright = "granular-bif"
root_doc = "site/index"
extensions = ["myst_parser", "sphinx.ext.autodoc", "sphinx.ext.doctest", "sphinx.ext.mathjax"]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
exclude_patterns = ["figures/*.json", "figures/*.pdf", "site/_extra"]
html_extra_path = ["_extra"]  # build/docs/html/index.html: a redirect to the index page
myst_heading_anchors = 3
html_theme = "alabaster"
# docstrings and pages have lines of up to 120 columns
html_theme_options = {"page_width": "1320px", "sidebar_width": "250px", "body_max_width": "1040px"}
html_title = "granular-bif"
default_role = "literal"  # `name` in docstrings and pages is code, as in the plain-text sources
highlight_language = "none"  # unlabelled blocks are commands and formulas, not Python
smartquotes = False  # u'' is a second derivative, not a quotation

autodoc_member_order = "bysource"
autodoc_default_options = {"members": True}
autodoc_typehints = "signature"
autodoc_typehints_format = "short"
autoclass_content = "class"


# The docstrings are plain text (the project's style): `name` for code, |x| for absolute values,
# a * b for products, aligned columns and indented displays. Read as reStructuredText, |x| would
# be a substitution, * an emphasis, and an aligned column's continuation line an unexpected
# indentation. So before autodoc parses a docstring: a paragraph with lines of different
# indentation (a column table) or indented as a whole (a display) becomes a literal block, as it
# reads in the source, and | and * outside `...` are taken as the characters they are.
_BULLET = re.compile(r"(\s*)([*-]|\d+\.) ")
_SPECIAL = re.compile(r"([|*])")


def _indent(line: str) -> int:
    return len(line) - len(line.lstrip())


def _is_list(paragraph: list[str]) -> bool:
    """Bullet or numbered items at one indentation, their continuation lines under the item's text."""
    first = _BULLET.match(paragraph[0])
    if first is None:
        return False
    base = len(first.group(1))
    for line in paragraph:
        item = _BULLET.match(line)
        if item is not None and len(item.group(1)) == base:
            continue
        if _indent(line) <= base:
            return False
    return True


def _escaped(line: str) -> str:
    bullet = _BULLET.match(line)
    prefix, line = (bullet.group(0), line[bullet.end():]) if bullet else ("", line)
    parts = line.split("`")
    for i in range(2, len(parts), 2):  # `Constant`s: a literal ends only before a space or punctuation
        if parts[i][:1].isalnum():
            parts[i] = "\\ " + parts[i]
    return prefix + "`".join(_SPECIAL.sub(r"\\\1", part) if i % 2 == 0 else part for i, part in enumerate(parts))


def _plain_text(app, what, name, obj, options, lines: list[str]) -> None:
    paragraphs, current = [], []
    for line in lines:
        if line.strip():
            current.append(line)
        elif current:
            paragraphs.append(current)
            current = []
    if current:
        paragraphs.append(current)
    out: list[str] = []
    after_list = False
    for paragraph in paragraphs:
        indents = {_indent(line) for line in paragraph}
        if _is_list(paragraph):
            out += [_escaped(line) for line in paragraph]
            after_list = True
        elif (len(indents) > 1 or min(indents) >= 4) and not (after_list and min(indents) == 2):
            out += ["::", ""] + ["    " + line for line in paragraph]
            after_list = False
        else:
            out += [_escaped(line) for line in paragraph]
            after_list = after_list and min(indents) > 0
        out.append("")
    lines[:] = out


def _signature(app, what, name, obj, options, signature, return_annotation):
    """A dataclass field's default_factory shows as <factory>, which the Python domain cannot
    parse (the whole signature would then be shown as raw text): shown as ... instead."""
    if signature is not None:
        signature = signature.replace("<factory>", "...")
    return signature, return_annotation


def setup(app):
    app.connect("autodoc-process-docstring", _plain_text)
    app.connect("autodoc-process-signature", _signature)
