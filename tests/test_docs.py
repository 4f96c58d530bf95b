"""The docs and docstrings cite only what exists: files of the repository and importable names.

Every backquoted path from the repository's top (``common/...``, ``docs/...``, ...) with a file
extension, in the README, ``docs/``, ``launch/`` and the docstrings and comments of the source
tree, must exist in the repository, and every backquoted dotted name starting with
``graspstate.`` must import (a module, or an attribute of one).
"""

from __future__ import annotations

import importlib
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DOCS = [*REPO.glob("*.md"), *REPO.glob("docs/*.md"), *REPO.glob("launch/*.md")]
SOURCES = [p for root in ("common", "services", "cli") for p in (REPO / root).rglob("*.py")]
NAME = re.compile(r"`~?(graspstate(?:\.\w+)+)`")
TOP = ("common", "services", "cli", "docs", "tests", "schemas", "launch", "recordings", ".ci")
_TOPS = "|".join(re.escape(t) for t in TOP)
PATH = re.compile(rf"`((?:{_TOPS})/[\w./*-]*\.(?:py|md|yaml|json|urdf|mcap|png|obj|toml))`")


def _resolves(dotted: str) -> bool:
    parts = dotted.split(".")
    for i in range(len(parts), 1, -1):
        try:
            obj: object = importlib.import_module(".".join(parts[:i]))
        except ModuleNotFoundError:
            continue
        for attr in parts[i:]:
            if not hasattr(obj, attr):
                return False
            obj = getattr(obj, attr)
        return True
    return False


@pytest.mark.parametrize("path", DOCS + SOURCES, ids=lambda p: str(p.relative_to(REPO)))
def test_cited_files_and_names_exist(path: Path) -> None:
    text = path.read_text(encoding="utf-8")
    missing = [m for m in PATH.findall(text)
               if not (list(REPO.glob(m)) if "*" in m else (REPO / m).exists())]
    unresolved = [n for n in NAME.findall(text) if not _resolves(n)]
    assert missing == [] and unresolved == [], (missing, unresolved)
