"""The viewer's front end as the notebook widget needs it: one ES module.

The page loads ``static/page.js``, which imports ``viewer.js``, which imports
``camera.js``, ``transfer.js`` and ``modes.js`` (which imports ``transfer.js``'s
colour conversions), each from the server. A notebook
widget's module comes as text over the comm channel (anywidget's ``_esm``), where
relative imports resolve nowhere, so :func:`widget_esm` joins the same files into one module: each
file's own code, its ``import ... from "./x.js";`` lines dropped (the names they
import are then defined above it), in dependency order. No build tool and no copy:
the files the page serves are the files the widget runs.
"""

from __future__ import annotations

import os
import re

STATIC = os.path.join(os.path.dirname(__file__), "static")
#: The widget's modules, each after those it imports.
WIDGET_MODULES = ("camera.js", "transfer.js", "modes.js", "viewer.js", "widget.js")
_LOCAL_IMPORT = re.compile(r'^import \{[^}]*\} from "\./[a-z]+\.js";\n', re.MULTILINE)


def read(name: str) -> str:
    with open(os.path.join(STATIC, name), encoding="utf-8") as f:
        return f.read()


def widget_esm() -> str:
    """The widget's front end: ``widget.js`` and what it imports, as one module."""
    parts = []
    for name in WIDGET_MODULES:
        text = read(name)
        stripped = _LOCAL_IMPORT.sub("", text)
        if re.search(r"^import ", stripped, re.MULTILINE):
            raise RuntimeError(f"{name}: an import the bundler cannot resolve (only 'import {{...}} from \"./x.js\";')")
        parts.append(f"// ---- {name}\n{stripped}")
    return "\n".join(parts)


def widget_css() -> str:
    return read("viewer.css")
