"""Frames per CAN ID with bounded memory, whatever the bus carries.

A node counts the frames of every ID it sees; a bus flooded with 200,000
distinct extended IDs must not give it 200,000 counters (issue 20: +26 MiB a
node, a 3.26 MB summary). :class:`IdCounts` is a ``dict`` ID -> frames for
the *known* IDs (those of the CAN matrix, given by the node) and the first
``spare`` others, exactly; every further ID goes into one bucket
(``other_frames``) with a count of the distinct IDs seen in it, exact up to
``distinct_cap`` and reported as capped beyond.
"""
from __future__ import annotations

from collections.abc import Iterable
from typing import Any

DEFAULT_SPARE = 64  # IDs outside the known ones counted exactly (first come)
DEFAULT_DISTINCT_CAP = 4096  # distinct IDs remembered in the bucket


class IdCounts(dict):
    """ID -> frames (exact for known IDs and ``spare`` others), plus one bucket."""

    def __init__(self, known: Iterable[int] = (), spare: int = DEFAULT_SPARE,
                 distinct_cap: int = DEFAULT_DISTINCT_CAP) -> None:
        super().__init__()
        self.known: set[int] = set(known)
        self.spare = spare
        self.distinct_cap = distinct_cap
        self._spare_used = 0
        self.other_frames = 0
        self._other_ids: set[int] = set()
        self.other_ids_capped = False

    def know(self, ids: Iterable[int]) -> None:
        """More IDs to count exactly (the node's matrix)."""
        self.known.update(ids)

    def add(self, arbitration_id: int, frames: int = 1) -> None:
        if arbitration_id in self:
            self[arbitration_id] += frames
        elif arbitration_id in self.known:
            self[arbitration_id] = frames
        elif self._spare_used < self.spare:
            self._spare_used += 1
            self[arbitration_id] = frames
        else:
            self.other_frames += frames
            if not self.other_ids_capped:
                self._other_ids.add(arbitration_id)
                if len(self._other_ids) >= self.distinct_cap:
                    self.other_ids_capped = True

    @property
    def total(self) -> int:
        return sum(self.values()) + self.other_frames

    def other_summary(self) -> dict[str, Any] | None:
        """The bucket (None when empty): frames, distinct IDs (capped: at least)."""
        if not self.other_frames:
            return None
        return {"frames": self.other_frames, "distinct_ids": len(self._other_ids),
                "distinct_ids_capped": self.other_ids_capped}
