"""Which split (train, val, ...) each mission of a conversion belongs to: the split YAML."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class MissionSplit:
    """Which split each mission belongs to (a split YAML: ``default``, ``<split>: [missions]``, ``exclude``)."""

    default: str = "train"
    assignments: dict[str, str] = field(default_factory=dict)
    exclude: set[str] = field(default_factory=set)

    @classmethod
    def from_yaml(cls, path: str | Path) -> MissionSplit:
        import yaml

        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"split file {path} does not exist")
        raw = yaml.safe_load(path.read_text()) or {}
        if not isinstance(raw, dict):
            raise ValueError(f"split file {path}: expected a mapping of split name -> list of missions")
        default = str(raw.pop("default", "train"))
        exclude = {str(m) for m in (raw.pop("exclude", None) or [])}
        assignments: dict[str, str] = {}
        for split, missions in raw.items():
            if not isinstance(missions, list):
                raise ValueError(f"split file {path}: '{split}' must list mission names, got {missions!r}")
            for m in missions:
                if str(m) in assignments:
                    raise ValueError(
                        f"split file {path}: mission {m} is in both {assignments[str(m)]} and {split}"
                    )
                assignments[str(m)] = str(split)
        return cls(default, assignments, exclude)

    def split_of(self, mission: str) -> str | None:
        """The mission's split, or None if it is excluded."""
        if mission in self.exclude:
            return None
        return self.assignments.get(mission, self.default)
