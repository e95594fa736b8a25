"""The bus load of one run's command frames: frames and bits on the wire.

Each transmitted command is one frame of the DBC (TractionCommand 0x0C8,
SteeringCommand 0x0C9, their DLC from the DBC), its payload what the
controller process would send: the value clamped to the signal's DBC range,
the alive counter 0, 1, ..., 15, 0, ... per frame ID, the E2E CRC-8
(:class:`hil.common.codec.Codec`), and, as on the authenticated link, the
SecOC freshness (4 · sample count) and a 24-bit MAC: the run's key is not known
offline, so the MAC is that of a fixed model key (its stuff bits are those of
24 pseudo-random bits, as on the bus). Its length on the wire is
:func:`hil.common.framelen.frame_length` in the chosen mode: ``exact`` (the
bit image with stuffing, from the payload), ``worst`` or ``nostuff``
(data independent).
"""
from __future__ import annotations

from collections.abc import Iterable, Mapping
from functools import lru_cache

from hil.common.codec import Codec, SteeringCommand, TractionCommand
from hil.common.e2e import COUNTER_MODULO
from hil.common.framelen import frame_length

COMMAND_MESSAGES = (("traction", "TractionCommand", TractionCommand),
                    ("steering", "SteeringCommand", SteeringCommand))


@lru_cache(maxsize=1)
def _codec() -> Codec:
    return Codec()


@lru_cache(maxsize=1)
def _model_mac():
    from hil.common.secoc import Mac

    return Mac(bytes(16))


def model_frame(message: str, frame_cls: type, value: float, index: int) -> bytes:
    """The payload of the ``index``-th frame of ``message`` carrying ``value``,
    sealed as the authenticated link does (freshness 4 · index, the model key)."""
    codec = _codec()
    frame_id = codec.frame_id(message)
    msg = codec.encode(codec.saturate(frame_cls(float(value), index % COUNTER_MODULO)))
    fv = 4 * index
    secoc = codec.secoc_spec(message)
    if secoc is None:
        raise ValueError(f"{message} is not a SecOC PDU")
    mac = _model_mac().tag(frame_id.to_bytes(2, "big") + codec.mac_payload(frame_id, msg.data)
                           + fv.to_bytes(8, "big"), secoc.mac_bits)
    return bytes(codec.seal(msg, fv, mac).data)


def command_bits(values_by_command: Mapping[str, Iterable[float]], mode: str = "exact"
                 ) -> dict[str, int]:
    """``{traction_frames, traction_bits, steering_frames, steering_bits,
    command_frames, command_bits}`` for the values each command transmitted,
    in send order."""
    codec = _codec()
    out: dict[str, int] = {}
    for command, message, frame_cls in COMMAND_MESSAGES:
        frame_id = codec.frame_id(message)
        values = list(values_by_command.get(command, ()))
        if mode == "exact":
            bits = 0
            for i, value in enumerate(values):
                bits += frame_length(frame_id, model_frame(message, frame_cls, value, i))
        else:
            bits = len(values) * frame_length(frame_id, bytes(codec.length(message)), mode=mode)
        out[f"{command}_frames"] = len(values)
        out[f"{command}_bits"] = bits
    out["command_frames"] = out["traction_frames"] + out["steering_frames"]
    out["command_bits"] = out["traction_bits"] + out["steering_bits"]
    return out
