"""Message classes of the CAN matrix, for load per class.

The classes come from the DBC (its ``HilMessageClass`` attribute) through
``hil.common.codec.Codec().message_class``. IDs the matrix does not know, and
every extended-ID frame (the matrix uses standard IDs only), are "other".
"""
from __future__ import annotations

import logging
from collections.abc import Callable

logger = logging.getLogger(__name__)

def _message_classes() -> tuple[str, ...]:
    try:
        from hil.common.codec import Codec  # local import: the codec loads the DBC

        return Codec().message_classes
    except Exception as exc:  # noqa: BLE001 - missing/broken DBC must not stop a bus-load report
        logger.warning("CAN matrix not available (%s): every ID is classed 'other'", exc)
        return ("other",)


MESSAGE_CLASSES = _message_classes()

Classifier = Callable[[int], str]
CACHE_LIMIT = 4096  # (ID, IDE) pairs remembered by CachedClassifier


def id_key(arbitration_id: int, is_extended: bool) -> str:
    """JSON key of an ID: ``"0x%03X"`` standard, ``"0x%08X"`` extended."""
    return f"0x{arbitration_id:08X}" if is_extended else f"0x{arbitration_id:03X}"


def other(_arbitration_id: int) -> str:
    return "other"


def default_classifier() -> Classifier:
    """``Codec().message_class`` (from the project DBC), or "other" for all if it cannot load."""
    try:
        from hil.common.codec import Codec  # local import: the codec loads the DBC

        return Codec().message_class
    except Exception as exc:  # noqa: BLE001 - missing/broken DBC must not stop a bus-load report
        logger.warning("CAN matrix not available (%s): every ID is classed 'other'", exc)
        return other


class CachedClassifier:
    """Memoises a classifier per (ID, IDE); guards against unknown answers."""

    def __init__(self, classify: Classifier | None = None) -> None:
        self._classify = classify if classify is not None else default_classifier()
        self._cache: dict[tuple[int, bool], str] = {}

    def __call__(self, arbitration_id: int, is_extended: bool = False) -> str:
        key = (arbitration_id, is_extended)
        message_class = self._cache.get(key)
        if message_class is None:
            message_class = "other"
            if not is_extended:
                try:
                    message_class = self._classify(arbitration_id)
                except Exception:  # noqa: BLE001 - an unknown ID may raise in a strict codec
                    message_class = "other"
                if message_class not in MESSAGE_CLASSES:
                    message_class = "other"
            if len(self._cache) < CACHE_LIMIT:  # a flood of IDs: classified, not cached
                self._cache[key] = message_class
        return message_class
