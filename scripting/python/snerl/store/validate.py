"""Full validation of a dataset directory: the engine's validator (``snerl._snerl``), the one
that also guards every dataset the engine opens, as :class:`Issue` objects.

Each issue names the file (relative to the dataset directory), the tensor or field, the
(scene, view) index where it applies, and what was expected.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Issue:
    file: str
    field: str
    message: str
    index: tuple | None = None

    def __str__(self) -> str:
        where = f" index {list(self.index)}" if self.index is not None else ""
        return f"{self.file}: {self.field}{where}: {self.message}"


def validate(root) -> list[Issue]:
    """All problems found in the dataset at ``root`` (an empty list means valid)."""
    from snerl import _snerl

    root = Path(root)
    return [_issue(root, p) for p in _snerl.validate_dataset(str(root))]


def _issue(root: Path, problem: dict) -> Issue:
    path = Path(problem["path"])
    try:
        file = path.relative_to(root).as_posix()
    except ValueError:
        file = str(path)
    index = tuple(i for i in (problem["scene"], problem["view"]) if i is not None)
    return Issue(file, problem["tensor"], problem["message"], index or None)


def format_issues(issues: list[Issue]) -> str:
    return "\n".join(str(i) for i in issues)


__all__ = ["Issue", "validate", "format_issues"]
