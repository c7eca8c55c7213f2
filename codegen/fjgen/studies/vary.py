"""The axes of ``fjgen sweep``: a varied config key and its levels (the types the sweep and its
figures share), and the sweep's one error."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


class SweepError(ValueError):
    """A sweep request fjgen cannot honour; ``str()`` is one line for the user."""


@dataclass(frozen=True)
class Level:
    """One level of a varied key: an absolute value, or a factor of the config's value."""

    value: Any  #: the absolute value, or the factor 1 + p/100 when ``relative``
    relative: bool = False
    label: Any = None  #: what the table shows: the value, or the percentage p

    def resolve(self, base: Any, key: str) -> Any:
        if not self.relative:
            return self.value
        if isinstance(base, bool) or not isinstance(base, (int, float)):
            raise SweepError(
                f"--vary {key}: a percentage needs a number in the config to scale, it has "
                f"{'nothing' if base is None else repr(base)}; give absolute levels"
            )
        return _tidy(base * self.value)


@dataclass(frozen=True)
class Vary:
    """One axis of the sweep: a config key and its levels."""

    key: str  #: as given, e.g. ``joints.*.plant.stiffness``
    path: tuple[str, ...]  #: the key's segments
    levels: tuple[Level, ...]

    @property
    def relative(self) -> bool:
        return self.levels[0].relative

    @property
    def column(self) -> str:
        """Table column of this axis: the key, with ``[%]`` when its levels are percentages."""
        return f"{self.key} [%]" if self.relative else self.key

    @property
    def is_plant(self) -> bool:
        return len(self.path) == 4 and self.path[0] == "joints" and self.path[2] == "plant"


def _tidy(x: float) -> float | int:
    """A level as the table shows it: integral values as int, the rest rounded to 12 digits."""
    x = float(f"{x:.12g}")
    return int(x) if x.is_integer() and abs(x) < 2**53 else x
