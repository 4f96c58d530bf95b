"""The tuning set and the reporting set of simulated runs (``recordings/sets.yaml``).

A set names a realism level and a list of ``(variant, seed)`` runs, each simulated for every
experiment. The estimator's parameters may be chosen on the tuning set only; the documented
figures come from the reporting set. :func:`load_sets` reads and checks the file; errors name the
set and entry.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import yaml

from graspstate.services.sim import realism

SETS_FILE = Path("recordings") / "sets.yaml"  # relative to the repository's top folder


@dataclass(frozen=True)
class RunSpec:
    """One simulated run of a set: its variant and seed."""

    variant: int
    seed: int

    def file_name(self, scenario: str) -> str:
        return f"{scenario}_v{self.variant}_s{self.seed}.mcap"


@dataclass(frozen=True)
class RunSet:
    name: str
    realism: str
    runs: tuple[RunSpec, ...]


def load_sets(path: Path = SETS_FILE) -> dict[str, RunSet]:
    """Every set in ``path``; raises ValueError naming the file, set and entry at fault, and
    when a variant or a seed is in two sets (a run cannot be both tuned on and reported)."""
    try:
        data = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ValueError(f"{path}: cannot read the run sets ({exc})") from None
    if not isinstance(data, dict) or not data:
        raise ValueError(f"{path}: expected a mapping of set names to sets")
    sets: dict[str, RunSet] = {}
    for name, body in data.items():
        where = f"{path}: set `{name}`"
        if not isinstance(body, dict) or not isinstance(body.get("runs"), list):
            raise ValueError(f"{where}: expected keys `realism` and `runs` (a list)")
        level = str(body.get("realism", "paper"))
        try:
            realism.level(level)
        except ValueError as exc:
            raise ValueError(f"{where}: {exc}") from None
        runs = []
        for i, entry in enumerate(body["runs"]):
            if (not isinstance(entry, dict) or set(entry) != {"variant", "seed"}
                    or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 0
                               for v in entry.values())):
                raise ValueError(f"{where}, run {i}: expected {{variant: K, seed: S}} with "
                                 f"integers >= 0, got {entry!r}")
            runs.append(RunSpec(entry["variant"], entry["seed"]))
        sets[str(name)] = RunSet(str(name), level, tuple(runs))
    # A reported run must differ from every tuned one in what happened, not only in noise.
    for key in ("variant", "seed"):
        seen: dict[int, str] = {}
        for s in sets.values():
            for r in s.runs:
                other = seen.setdefault(getattr(r, key), s.name)
                if other != s.name:
                    raise ValueError(f"{path}: {key} {getattr(r, key)} is in both `{other}` "
                                     f"and `{s.name}`")
    return sets
