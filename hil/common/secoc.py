"""SecOC building blocks (AUTOSAR SecOC style): the long-term key, AES-CMAC
truncated to the DBC's MAC length, session keys, and the receiver's
reconstruction of a full freshness value from its truncated bits.

The key (AES-128, 16 bytes) comes from a file (32 hexadecimal digits, or the
16 raw bytes) or from the environment variable ``HIL_SECOC_KEY`` (32 hex
digits); a run on test buses may draw a throw-away key. It is never logged:
:class:`SecOcKey` shows only where it came from and its key check value (the
first 3 bytes of AES-CMAC(key, "hil-secoc-kcv"), what key management tools
show to tell two keys apart without revealing them).

The link protocol (sessions, who sends what, the refusal causes) is
:mod:`hil.link.secoc`; the positions of the freshness and MAC bits come from
the DBC (:class:`hil.common.codec.SecOcSpec`).
"""
from __future__ import annotations

import os
import stat
from collections.abc import Mapping
from pathlib import Path

from cryptography.hazmat.primitives.ciphers import algorithms
from cryptography.hazmat.primitives.cmac import CMAC

from hil.common.errors import UsageError

KEY_ENV = "HIL_SECOC_KEY"
KEY_BYTES = 16  # AES-128
SESSION_LABEL = b"hil-secoc-session\x00"
KCV_LABEL = b"hil-secoc-kcv"


class SecOcKeyError(UsageError):
    """A key that cannot be used (one line, never containing the key; exit 2)."""


class SecOcKey:
    """The long-term SecOC key; its bytes never appear in a repr, a log or a summary."""

    __slots__ = ("_key", "origin")

    def __init__(self, key: bytes, origin: str) -> None:
        if not isinstance(key, (bytes, bytearray)) or len(key) != KEY_BYTES:
            raise SecOcKeyError(f"a SecOC key is {KEY_BYTES} bytes (AES-128); {origin} holds "
                            f"{len(key) if isinstance(key, (bytes, bytearray)) else '?'}")
        self._key = bytes(key)
        self.origin = origin

    @classmethod
    def parse(cls, text: bytes, origin: str) -> SecOcKey:
        """32 hexadecimal digits (blanks around ignored), or exactly 16 raw bytes."""
        stripped = text.strip()
        if len(stripped) == 2 * KEY_BYTES:
            try:
                return cls(bytes.fromhex(stripped.decode("ascii")), origin)
            except (UnicodeDecodeError, ValueError):
                pass
        if len(text) == KEY_BYTES:
            return cls(text, origin)
        raise SecOcKeyError(f"{origin}: not a SecOC key (32 hexadecimal digits or 16 raw bytes)")

    @classmethod
    def from_file(cls, path: str | Path) -> SecOcKey:
        path = Path(path)
        try:
            mode = path.stat().st_mode
            if mode & (stat.S_IROTH | stat.S_IWOTH):
                raise SecOcKeyError(f"SecOC key file {path} is readable or writable by others "
                                f"(mode {stat.S_IMODE(mode):o}): chmod 600 it")
            data = path.read_bytes()
        except OSError as exc:
            raise SecOcKeyError(f"SecOC key file {path}: {exc.strerror or exc}") from None
        return cls.parse(data, f"key file {path}")

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None) -> SecOcKey | None:
        value = (os.environ if environ is None else environ).get(KEY_ENV)
        if not value:
            return None
        return cls.parse(value.encode("utf-8", "replace"), f"${KEY_ENV}")

    @classmethod
    def generate(cls) -> SecOcKey:
        """A throw-away key for one run on test buses."""
        return cls(os.urandom(KEY_BYTES), "throw-away")

    def hex(self) -> str:
        """The key as hex: only to hand it to a child process through its environment."""
        return self._key.hex()

    @property
    def check_value(self) -> str:
        """Key check value (6 hex digits): tells keys apart, reveals nothing."""
        return f"{Mac(self._key).tag(KCV_LABEL, 24):06X}"

    def mac(self) -> Mac:
        return Mac(self._key)

    def session_key(self, challenge: int, session: int) -> bytes:
        """The session key for a (controller challenge, vehicle session value) pair."""
        return Mac(self._key).full(SESSION_LABEL + challenge.to_bytes(4, "big")
                                   + session.to_bytes(4, "big"))

    def __repr__(self) -> str:
        return f"SecOcKey(<hidden>, origin={self.origin!r})"

    __str__ = __repr__

    def __reduce__(self):  # never pickled into a forked node's arguments by accident
        raise TypeError("a SecOcKey is not pickled; pass it through the environment")


class Mac:
    """AES-CMAC with one key, the key schedule computed once."""

    __slots__ = ("_cmac",)

    def __init__(self, key: bytes) -> None:
        self._cmac = CMAC(algorithms.AES(bytes(key)))

    def full(self, data: bytes) -> bytes:
        cmac = self._cmac.copy()
        cmac.update(data)
        return cmac.finalize()

    def tag(self, data: bytes, bits: int) -> int:
        """The ``bits`` most significant bits of the CMAC (AUTOSAR truncation)."""
        return int.from_bytes(self.full(data), "big") >> (128 - bits)

    def __repr__(self) -> str:
        return "Mac(<hidden>)"


def freshness_candidates(last: int | None, truncated: int, bits: int) -> tuple[int, int | None]:
    """(the newer, the older) full freshness values that end in ``truncated``:
    the smallest value > ``last`` with those low bits, and the one a span of
    2**bits below it (<= ``last``: what a repeated or replayed frame carries).
    No value accepted yet: the session's counters start at 0, so the high part
    is 0."""
    span = 1 << bits
    if last is None:
        return truncated, None
    newer = (last & ~(span - 1)) | truncated
    if newer <= last:
        newer += span
    older = newer - span
    return newer, older if older >= 0 else None


def load_key(key_file: str | Path | None, environ: Mapping[str, str] | None = None
             ) -> SecOcKey | None:
    """The key from ``key_file`` if given, else from ``$HIL_SECOC_KEY``, else None."""
    if key_file is not None:
        return SecOcKey.from_file(key_file)
    return SecOcKey.from_env(environ)
