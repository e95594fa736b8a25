"""The link's frame IDs, cycle times and LSBs as the tests use them, read from
the CAN matrix through the codec (``dbc/hil_vehicle.dbc``), never copied.

tests/unit/test_dbc.py is the one place that pins the literal values: a DBC
edit that moves an ID or a cycle time fails there, on purpose, and nowhere else.
A test that means "the traction command frame" writes ``ID_T``; one that
tests a spelling (a fault rule's text, a help text) keeps its literal.
"""
from __future__ import annotations

from hil.common.codec import Codec

CODEC = Codec()

ID_T = CODEC.frame_id("TractionCommand")  # T
ID_D = CODEC.frame_id("SteeringCommand")  # δ
ID_HB = CODEC.frame_id("ControllerHeartbeat")
ID_CHALLENGE = CODEC.frame_id("SecOcChallenge")  # SecOC handshake, controller side
ID_POSE = CODEC.frame_id("PlantPose")
ID_MOTION = CODEC.frame_id("PlantMotion")
ID_AUTH = CODEC.frame_id("PlantStateAuth")  # SecOC authenticator of a state sample
ID_STATUS = CODEC.frame_id("PlantStatus")
ID_SYNC = CODEC.frame_id("SecOcSync")  # SecOC handshake, vehicle side
COMMAND_IDS = (ID_T, ID_D)
STATE_IDS = (ID_POSE, ID_MOTION)

# GenMsgCycleTime of the cyclic frames [s]
STATE_PERIOD_S = CODEC.cycle_time_s("PlantPose")  # the 100 Hz state sample
HEARTBEAT_PERIOD_S = CODEC.cycle_time_s("ControllerHeartbeat")
STATUS_PERIOD_S = CODEC.cycle_time_s("PlantStatus")


def hexid(frame_id: int) -> str:
    """An ID as the JSON summaries and reports key it: ``0x0C8``."""
    return f"0x{frame_id:03X}"


def lsb(message: str, field: str) -> float:
    """One LSB of a signal (its DBC scale), by DBC signal name or frame field."""
    return CODEC.signal_spec(message, field).scale


HEX_T, HEX_D, HEX_HB = hexid(ID_T), hexid(ID_D), hexid(ID_HB)
HEX_POSE, HEX_MOTION, HEX_STATUS = hexid(ID_POSE), hexid(ID_MOTION), hexid(ID_STATUS)
