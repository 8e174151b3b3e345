"""An asset set: the cars and tracks of one source, looked up by name."""
from __future__ import annotations

from dataclasses import dataclass

from ..errors import AssetError, ModelError
from ..model import CarConfig, CarFamily, Track


@dataclass(frozen=True)
class AssetSet:
    """Cars and tracks from one source, with lookups by name."""

    cars: tuple[CarFamily, ...]
    tracks: tuple[Track, ...]
    source: str

    def __post_init__(self) -> None:
        for what, items in (("car", [c.name for c in self.cars]), ("track", [t.name for t in self.tracks])):
            seen: dict[str, str] = {}
            for name in items:
                if name.lower() in seen:
                    raise AssetError(self.source, f"duplicate {what} name {name!r} (also {seen[name.lower()]!r}; "
                                                  f"names are matched case-insensitively)")
                seen[name.lower()] = name

    def car(self, name: str) -> CarFamily:
        """The car family named `name` (case-insensitive, an unambiguous prefix is enough)."""
        by_name = {c.name: c for c in self.cars}
        return by_name[match_name(name, list(by_name), "car")]

    def track(self, name: str) -> Track:
        """The track named `name` (case-insensitive, an unambiguous prefix is enough)."""
        by_name = {t.name: t for t in self.tracks}
        return by_name[match_name(name, list(by_name), "track")]

    def configurations(self) -> list[CarConfig]:
        """Every configuration of every car (24 for the seed cars), Main options first."""
        return [c for family in self.cars for c in family.configurations()]


def match_name(name: str, names: list[str], what: str) -> str:
    """The name matching case-insensitively, exactly or by an unambiguous prefix."""
    key = name.strip().lower()
    exact = [x for x in names if x.lower() == key]
    if exact:
        return exact[0]
    prefix = [x for x in names if x.lower().startswith(key)]
    if len(prefix) == 1:
        return prefix[0]
    raise ModelError(f"{'ambiguous' if prefix else 'unknown'} {what} {name!r}; valid: {', '.join(names)}")
