"""What the link's authentication costs on the bus, from a log's own frames.

For every frame of a secured PDU (the DBC's ``HilSecOcPdu = secured``:
commands, heartbeat) the bits it took against the bits of the same frame
without its SecOC freshness and MAC (the authentic payload only, its E2E CRC
recomputed: what the unauthenticated matrix would send); every frame of the
state authenticator and of the handshake counts whole. Lengths by the same
exact bit counter as the rest of the report (stuff bits of the actual MACs).
"""
from __future__ import annotations

import logging
from typing import Any

import numpy as np

from hil.common.framelen import frame_lengths_array

logger = logging.getLogger(__name__)


def authentication_cost(table: Any, bits: np.ndarray, mode: str,
                        codec: Any = None) -> dict[str, Any] | None:
    """Per message and in total: frames, bits, bits without SecOC, SecOC bits;
    None when the log has no frame of the link's SecOC messages. ``codec``: the
    project's matrix if already at hand."""
    from hil.common.e2e import compute_crc

    if codec is None:
        try:
            from hil.common.codec import Codec

            codec = Codec()
        except Exception as exc:  # noqa: BLE001 - a report without this section, not none
            logger.warning("no authentication cost: CAN matrix not available (%s)", exc)
            return None
    standard = ~table.is_extended & ~table.is_remote
    rows: dict[str, dict[str, Any]] = {}
    total_bits = total_without = total_frames = 0
    for name in codec.message_names:
        secoc = codec.secoc_spec(name)
        if secoc is None:
            continue
        frame_id = codec.frame_id(name)
        mask = standard & (table.arbitration_id == frame_id)
        count = int(mask.sum())
        if not count:
            continue
        spent = int(bits[mask].sum())
        if secoc.kind == "secured":
            keep = min(b for b in (secoc.freshness_start, secoc.mac_start) if b is not None) // 8
            data = table.data[mask].copy()
            data[:, keep:] = 0
            crc_byte = codec.spec(name).e2e.crc_byte
            for row in data:
                row[crc_byte] = compute_crc(frame_id, bytes(row[:keep]), crc_byte)
            without = int(frame_lengths_array(
                table.arbitration_id[mask], table.is_extended[mask], table.is_remote[mask],
                np.full(count, keep, dtype=np.int64), data, mode).sum())
        else:
            without = 0  # an authenticator or handshake frame exists only for SecOC
        rows[name] = {"id": f"0x{frame_id:03X}", "kind": secoc.kind, "frames": count,
                      "bits": spent, "bits_without_secoc": without,
                      "secoc_bits": spent - without}
        total_frames += count
        total_bits += spent
        total_without += without
    if not rows:
        return None
    return {"by_message": rows, "total": {"frames": total_frames, "bits": total_bits,
                                          "bits_without_secoc": total_without,
                                          "secoc_bits": total_bits - total_without}}


def merge_authentication(parts: list[dict[str, Any]], codec: Any) -> dict[str, Any] | None:
    """The :func:`authentication_cost` of a whole log from those of its blocks
    (sums of integers; the messages in the matrix's order, as one call gives)."""
    if codec is None or not parts:
        return None
    rows: dict[str, dict[str, Any]] = {}
    for name in codec.message_names:
        entries = [p["by_message"][name] for p in parts if name in p["by_message"]]
        if not entries:
            continue
        row = dict(entries[0])
        for key in ("frames", "bits", "bits_without_secoc", "secoc_bits"):
            row[key] = sum(e[key] for e in entries)
        rows[name] = row
    total = {key: sum(p["total"][key] for p in parts)
             for key in ("frames", "bits", "bits_without_secoc", "secoc_bits")}
    return {"by_message": rows, "total": total}
