"""Package discovery for the one-namespace layout (metadata lives in pyproject.toml).

The folders common/ and services/ at the top of the repository are installed as
graspstate.common and graspstate.services, so that `import graspstate.common...`
works and no top-level `common` or `services` package reaches site-packages.
"""

from pathlib import Path

from setuptools import setup

ROOTS = {
    "graspstate": "graspstate",
    "graspstate.common": "common",
    "graspstate.services": "services",
}


def _packages() -> list[str]:
    found = []
    for pkg, folder in ROOTS.items():
        for init in sorted(Path(folder).rglob("__init__.py")):
            rel = init.parent.relative_to(folder).parts
            found.append(".".join((pkg, *rel)))
    return found


setup(package_dir=ROOTS, packages=_packages())
