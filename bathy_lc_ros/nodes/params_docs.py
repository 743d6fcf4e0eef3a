"""The parameters table of docs/ros.md, generated from the config.

``python -m bathy_lc_ros.nodes.params_docs`` rewrites it in place.
"""
from __future__ import annotations

from pathlib import Path

from .params import parameter_specs


def params_markdown_table() -> str:
    """The parameters table of docs/ros.md, generated from the config's ``describe()``."""
    rows = ["| parameter | default | description | valid |", "|---|---|---|---|"]
    for name, default, help_text, constraints in parameter_specs():
        d = repr(default) if isinstance(default, str) else str(default).replace("True", "true")
        d = d.replace("False", "false")
        rows.append(f"| `{name}` | `{d}` | {help_text.replace('|', '/')} | {constraints} |")
    return "\n".join(rows) + "\n"


DOCS_BEGIN, DOCS_END = "<!-- params:begin -->\n", "<!-- params:end -->"


def update_docs_table(path) -> bool:
    """Rewrite the parameters table between the markers of ``path`` (docs/ros.md) → whether it changed."""
    path = Path(path)
    text = path.read_text()
    i, j = text.index(DOCS_BEGIN) + len(DOCS_BEGIN), text.index(DOCS_END)
    new = text[:i] + params_markdown_table() + text[j:]
    if new != text:
        path.write_text(new)
    return new != text


if __name__ == "__main__":  # python -m bathy_lc_ros.nodes.params_docs: regenerate the table in docs/ros.md
    docs = Path(__file__).resolve().parents[2] / "docs" / "ros.md"
    print(f"{docs}: {'updated' if update_docs_table(docs) else 'up to date'}")
