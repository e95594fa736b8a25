"""SecOC building blocks: AES-CMAC (RFC 4493), truncation, freshness
reconstruction, the key's sources, and that the key is never shown."""
from __future__ import annotations

import os

import can
import pytest

from hil.common.codec import Codec, FrameError
from hil.common.secoc import KEY_ENV, Mac, SecOcKey, SecOcKeyError, freshness_candidates, load_key
from tests.linkids import ID_T

RFC4493_KEY = bytes.fromhex("2b7e151628aed2a6abf7158809cf4f3c")


@pytest.mark.parametrize("message, tag", [
    ("", "bb1d6929e95937287fa37d129b756746"),
    ("6bc1bee22e409f96e93d7e117393172a", "070a16b46b4d4144f79bdd9dd04a287c"),
])
def test_aes_cmac_is_rfc_4493(message: str, tag: str) -> None:
    mac = Mac(RFC4493_KEY)
    assert mac.full(bytes.fromhex(message)).hex() == tag
    # truncation keeps the most significant bits (AUTOSAR SecOC)
    assert mac.tag(bytes.fromhex(message), 24) == int(tag[:6], 16)
    assert mac.tag(bytes.fromhex(message), 16) == int(tag[:4], 16)


@pytest.mark.parametrize("last, received, newer, older", [
    (None, 7, 7, None),  # a session's first frame: counters start at 0
    (0x1FE, 0xFF, 0x1FF, 0xFF),  # the next one
    (0x1FF, 0x00, 0x200, 0x100),  # the low byte wraps: the high part steps
    (0x1FF, 0xFF, 0x2FF, 0x1FF),  # the same value again: older = last (a repeat)
    (0x240, 0x30, 0x330, 0x230),  # below the last: only a full span later is newer
    (5, 3, 0x103, 3),
])
def test_freshness_is_rebuilt_above_the_last_accepted(last, received, newer, older) -> None:
    assert freshness_candidates(last, received, 8) == (newer, older)


def test_a_key_comes_from_a_file_or_the_environment_and_is_never_shown(tmp_path, caplog):
    raw = os.urandom(16)
    path = tmp_path / "link.key"
    path.write_text(raw.hex() + "\n")
    path.chmod(0o600)
    key = SecOcKey.from_file(path)
    assert key.hex() == raw.hex()
    (tmp_path / "raw.key").write_bytes(raw)
    (tmp_path / "raw.key").chmod(0o600)
    assert SecOcKey.from_file(tmp_path / "raw.key").hex() == raw.hex()
    assert load_key(None, {KEY_ENV: raw.hex().upper()}).hex() == raw.hex()
    assert load_key(None, {}) is None
    for shown in (repr(key), str(key), f"{key}", repr(key.mac())):
        assert raw.hex() not in shown.lower() and "hidden" in shown
    assert len(key.check_value) == 6 and key.check_value.lower() not in raw.hex()
    with pytest.raises(TypeError):
        import pickle

        pickle.dumps(key)


@pytest.mark.parametrize("content, mode, message", [
    ("abc", 0o600, "not a SecOC key"),
    ("zz" * 16, 0o600, "not a SecOC key"),
    ("00" * 15, 0o600, "not a SecOC key"),
    ("00" * 16, 0o644, "readable or writable by others"),
])
def test_bad_key_files_are_one_line_errors(tmp_path, content, mode, message) -> None:
    path = tmp_path / "bad.key"
    path.write_text(content)
    path.chmod(mode)
    with pytest.raises(SecOcKeyError, match=message) as info:
        SecOcKey.from_file(path)
    assert "\n" not in str(info.value)
    if len(content) >= 30:  # what could be a key is never echoed
        assert content not in str(info.value)
    with pytest.raises(SecOcKeyError, match="No such file"):
        SecOcKey.from_file(tmp_path / "missing.key")


def test_seal_writes_freshness_and_mac_where_the_dbc_says_and_the_crc_last() -> None:
    codec = Codec()
    msg = codec.encode(codec.frames.TractionCommand(traction_n=812.5, counter=3))
    assert bytes(msg.data[4:]) == bytes(4)  # the codec leaves the SecOC bits 0
    sealed = codec.seal(msg, 0x1A7, 0xABCDEF)
    assert sealed.data[4] == 0xA7  # low 8 bits of the freshness, bits 32..39
    assert int.from_bytes(sealed.data[5:8], "little") == 0xABCDEF  # bits 40..63
    assert codec.decode(sealed).traction_n == 812.5  # the CRC covers the whole frame
    assert codec.secoc_fields(ID_T, sealed.data) == (0xA7, 0xABCDEF)
    # the MAC input: the CRC byte and the SecOC bits 0, the rest as sent
    assert codec.mac_payload(ID_T, sealed.data) == bytes([0]) + bytes(sealed.data[1:4]) + bytes(4)
    flipped = bytearray(sealed.data)
    flipped[6] ^= 0x01
    with pytest.raises(FrameError, match="crc"):
        codec.decode(can.Message(arbitration_id=ID_T, is_extended_id=False, data=flipped))


def test_the_key_never_reaches_a_log_or_a_run_folder(tmp_path, caplog) -> None:
    """A whole authenticated run with every logger at DEBUG: the key's hex (and
    its bytes) appear in no log record and no file of the run folder."""
    import logging

    from hil.runner.embedded import run_embedded
    from hil.runner.finalize import finalize_run
    from hil.runner.options import RunOptions

    key = SecOcKey.generate()
    with caplog.at_level(logging.DEBUG):
        info = run_embedded(RunOptions(run_dir=tmp_path, duration_s=1.0, secoc_key=key))
        finalize_run(tmp_path, info, plots=False)
    secret = key.hex()
    assert info["controller_fault"] is None
    assert all(secret not in record.getMessage().lower() for record in caplog.records)
    checked = 0
    for path in tmp_path.rglob("*"):
        if path.is_file():
            data = path.read_bytes()
            assert secret.encode() not in data.lower() and bytes.fromhex(secret) not in data
            checked += 1
    assert checked >= 6
    assert key.check_value in (tmp_path / "plant_summary.json").read_text()
