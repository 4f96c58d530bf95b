"""Where the project's data is: package resources for models, a flag or the environment for
recordings.

- Models (the hand URDF and meshes, the object folders) ship inside the package
  ``graspstate.common.models`` and are found with :mod:`importlib.resources`, so an editable
  install, a wheel in site-packages and a copy on another PC all find them the same way.
- Recordings are data a user makes and moves, not part of the program: commands take them by
  path; where a command has a default set (``graspstate demo``, ``graspstate bench``), it looks
  in ``$GRASPSTATE_RECORDINGS`` if set, else in ``./recordings`` (the shipped ones, when run from
  a checkout of the repository).
- Message schemas are generated from the message definitions (:mod:`graspstate.common.schemas`),
  so every install has them; ``schemas/`` in the repository is their published copy.
"""

from __future__ import annotations

import os
from importlib.resources import files
from pathlib import Path

RECORDINGS_ENV = "GRASPSTATE_RECORDINGS"


def package_path(package: str, *parts: str) -> Path:
    """The file system path of resource ``parts`` inside ``package`` (e.g.
    ``package_path("graspstate.common.models", "hand")``); not checked for existence (whoever
    opens it names the path in its error). Raises ``ModuleNotFoundError`` for an unknown package
    and ``ValueError`` when the package is not installed as plain files (e.g. in a zip)."""
    root = files(package)
    if not isinstance(root, Path):
        raise ValueError(f"package {package} is not installed as plain files ({root}); "
                         "graspstate needs a regular (unzipped) install")
    return root.joinpath(*parts)


def recordings_dir(explicit: Path | None = None) -> Path:
    """The folder of default recordings: ``explicit`` if given, else ``$GRASPSTATE_RECORDINGS``,
    else ``./recordings``. Not checked for existence (callers say what they looked for)."""
    if explicit is not None:
        return Path(explicit)
    env = os.environ.get(RECORDINGS_ENV)
    return Path(env) if env else Path("recordings")
