"""The mission being flown (pure): its items, the current one, the ones reached, the hold at each."""

from __future__ import annotations

from gateway.mavlink.flight.types import MissionItem


class MissionPlan:
    """Items in ENU, ``seq`` the current item, ``reached`` the items reached in order (for
    MISSION_ITEM_REACHED); times in [s]."""

    def __init__(self) -> None:
        self.items: list[MissionItem] = []
        self.seq = 0
        self.reached: list[int] = []
        self._hold_until: float | None = None

    def replace(self, items: list[MissionItem]) -> None:
        """A new mission, from its first item."""
        self.items = list(items)
        self.seq = 0

    def restart(self) -> None:
        """Fly from the first item again."""
        self.seq = 0
        self._hold_until = None

    def current(self) -> MissionItem | None:
        """The item being flown; None past the end."""
        return self.items[self.seq] if self.seq < len(self.items) else None

    def held(self, t_s: float, hold_s: float) -> bool:
        """At the current item: True once it has been held ``hold_s`` since first called for it."""
        if self._hold_until is None:
            self._hold_until = t_s + hold_s
        if t_s < self._hold_until:
            return False
        self._hold_until = None
        return True

    def advance(self) -> bool:
        """The current item is reached; True when another one follows."""
        self.reached.append(self.seq)
        self.seq += 1
        return self.seq < len(self.items)
