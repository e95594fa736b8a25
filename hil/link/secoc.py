"""The authenticated link (AUTOSAR SecOC style): sessions, freshness, MACs,
and every refusal counted by cause. docs/reliability.md, "Authenticated link".

Frames (positions from the DBC, :class:`hil.common.codec.SecOcSpec`):

* **secured PDUs** (TractionCommand, SteeringCommand, ControllerHeartbeat)
  carry the low 8 bits of a 64-bit freshness value (FV) and the 24 most
  significant bits of AES-CMAC(session key, data ID ‖ payload ‖ FV);
* the **state authenticator** PlantStateAuth carries FV and MAC of the
  sample's PlantPose and PlantMotion (a secured I-PDU collection: the state
  frames stay as they are, the authenticator follows them, linked by the
  sample's alive counter);
* the **handshake**: SecOcChallenge (controller: a fresh random 32-bit value
  C) and SecOcSync (vehicle end: a fresh random 32-bit value S for the
  challenge it answers; S = 0: "no session, challenge me"), each with a 16-bit
  MAC under the long-term key.

Session key = AES-CMAC(K, "hil-secoc-session" ‖ C ‖ S). Each receiver's own
fresh value is in it (the controller's C for the state it receives, the
vehicle end's S for the commands and heartbeats), so no frame of any other
session, of yesterday's run with the same key file or of a previous key,
verifies. The controller adopts at most one S per challenge and draws a new
challenge whenever its session is dead; the vehicle end draws a new S for
every new challenge it accepts, and accepts one only when its session is dead
(no verified frame for ``session_timeout_s``): a replayed handshake frame
never replaces a live session, never rolls a counter back, never re-opens an
old session. The handshake's MAC guards only liveness (what it binds comes
back only through the session key, which needs K).

Freshness values start at 0 in each session and only go up; arming, the
safe state and re-arming never touch them. Heartbeat and state: a counter per
message, +1 per frame; the receiver rebuilds the full value as the smallest
one above the last accepted that ends in the received bits. Commands: FV =
4 · (the vehicle end's count of the state sample the command was computed
from, in this session) + (sends of this command at that sample, 0..3), so the
frame is bound to its sample; the vehicle end rebuilds the sample count from
its own (it sent the samples), gets the command's age from the sample's send
time, and refuses a command older than ``max_age_s``.

Refusal causes (counted per cause, each also a port rejection
``secoc_<cause>``): ``mac`` (verifies under no key in use: forged, corrupted
by a key holder, another key, an older session), ``replay`` (a genuine frame
of this session at or below the last accepted freshness: repeated, replayed,
rolled back), ``previous_session`` (verifies under the session before the
last handshake: a replay across a restart), ``no_session`` (no session yet),
``expired`` (a genuine command older than the bound), ``sync_mac`` (a
handshake frame whose MAC fails), ``stale_sync`` (a handshake answer to a
challenge already used), ``sync_refused`` (a new challenge while the session
is alive), ``candidates_full`` (more state frames of one sample than kept
while its authenticator is awaited).

Without a key (``key=None``) the link is E2E only: nothing is sealed or
checked (freshness and MAC bits are 0), and a command's age is not known.
"""
from __future__ import annotations

import itertools
import logging
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from hil.common.e2e import AliveCounter
from hil.common.secoc import Mac, SecOcKey, freshness_candidates

if TYPE_CHECKING:
    import can

    from hil.common.codec import Codec

logger = logging.getLogger(__name__)

REFUSAL_CAUSES = ("mac", "replay", "previous_session", "no_session", "expired", "sync_mac",
                  "stale_sync", "sync_refused", "candidates_full")
SUBS_PER_SAMPLE = 4  # command sends per command and sample the freshness can number
SAMPLE_RING = 256  # send times of the last samples kept by the vehicle end
OLDER_WINDOWS = 4  # 64-sample windows a command's sample is looked for in (2.56 s)


@dataclass(frozen=True)
class SecOcConfig:
    session_timeout_s: float = 0.3  # no verified frame this long: the session is dead [s]
    sync_period_s: float = 0.1  # challenge / "no session" repeated this often until answered [s]
    max_candidates: int = 4  # state frames kept per message and sample until its authenticator


class _Session:
    """One session: its key and the freshness state of both directions."""

    __slots__ = ("challenge", "mac", "rx_last", "sample_fv", "sample_times", "tx_next", "value")

    def __init__(self, mac: Mac | None, challenge: int, value: int) -> None:
        self.mac = mac
        self.challenge = challenge
        self.value = value
        self.rx_last: dict[int, int] = {}  # data ID -> last accepted full FV
        self.tx_next: dict[int, int] = {}  # data ID -> next FV to send
        self.sample_fv = 0  # vehicle: samples sent; controller: unused
        self.sample_times = [float("nan")] * SAMPLE_RING  # vehicle: send time of sample FV


def _nonce(random: Callable[[], int]) -> int:
    while True:
        value = random() & 0xFFFFFFFF
        if value:
            return value


class LinkSecurity:
    """What both ends share: the key, the sessions, sealing and checking secured PDUs."""

    def __init__(self, codec: Codec, key: SecOcKey | None, port: Any,
                 config: SecOcConfig | None = None,
                 random: Callable[[], int] | None = None) -> None:
        self.codec = codec
        self.port = port  # hil.common.port.BusPort: sends, and counts every refusal
        self.key = key
        self.config = config or SecOcConfig()
        self._random = random or (lambda: int.from_bytes(os.urandom(4), "big"))
        self._long_mac = key.mac() if key is not None else None
        self.current: _Session | None = None if key is not None else _Session(None, 0, 0)
        self.previous: _Session | None = None
        self.refused = dict.fromkeys(REFUSAL_CAUSES, 0)
        self.verified = 0
        self.sessions = 0
        self.last_verified_s: float | None = None
        self.challenge_id = codec.frame_id(codec.secoc_messages("challenge")[0])
        self.sync_id = codec.frame_id(codec.secoc_messages("sync")[0])
        auth = codec.secoc_messages("authenticator")[0]
        self.auth_id = codec.frame_id(auth)
        self.auth_name = auth
        specs = {n: spec for n in codec.message_names
                 if (spec := codec.secoc_spec(n)) is not None}  # the SecOC PDUs
        self.authentic_ids = tuple(codec.frame_id(n) for n in specs[auth].authentic)
        self.fv_bits = {codec.frame_id(n): specs[n].freshness_bits
                        for n in (*codec.secoc_messages("secured"), auth)}
        self.mac_bits = {codec.frame_id(n): spec.mac_bits for n, spec in specs.items()}
        self._counters = {self.challenge_id: AliveCounter(), self.sync_id: AliveCounter()}

    @property
    def authenticated(self) -> bool:
        return self.key is not None

    def alive(self, now_s: float) -> bool:
        """A session whose last verified frame is at most ``session_timeout_s`` old."""
        return (self.key is not None and self.current is not None
                and self.last_verified_s is not None
                and now_s - self.last_verified_s <= self.config.session_timeout_s + 1e-9)

    def refuse(self, cause: str, msg: can.Message | None, now_s: float, detail: str = "") -> None:
        self.refused[cause] += 1
        self.port.rejections.reject("secoc_" + cause, msg, now_s, detail)

    # --------------------------------------------------------------- MACs
    def _mac_input(self, arbitration_id: int, data: bytes | bytearray, fv: int) -> bytes:
        return (arbitration_id.to_bytes(2, "big") + self.codec.mac_payload(arbitration_id, data)
                + fv.to_bytes(8, "big"))

    def _tag(self, session: _Session, arbitration_id: int, data: bytes | bytearray,
             fv: int) -> int:
        assert session.mac is not None, "a MAC only in an authenticated session"
        return session.mac.tag(self._mac_input(arbitration_id, data, fv),
                               self.mac_bits[arbitration_id])

    def _sync_tag(self, arbitration_id: int, nonce: int, bound: int) -> int:
        assert self._long_mac is not None, "a handshake only with a key"
        return self._long_mac.tag(arbitration_id.to_bytes(2, "big") + nonce.to_bytes(4, "big")
                                  + bound.to_bytes(4, "big"), self.mac_bits[arbitration_id])

    def _verified(self, now_s: float) -> None:
        self.verified += 1
        self.last_verified_s = now_s

    def _check_counter(self, session: _Session, msg: can.Message) -> tuple[str, int | None]:
        """("ok", fv) / ("replay", None) / ("mac", None) for a counter-freshness PDU."""
        arbitration_id = msg.arbitration_id
        fv_t, mac = self.codec.secoc_fields(arbitration_id, msg.data)
        newer, older = freshness_candidates(session.rx_last.get(arbitration_id), fv_t,
                                            self.fv_bits[arbitration_id])
        if self._tag(session, arbitration_id, msg.data, newer) == mac:
            return "ok", newer
        if older is not None and self._tag(session, arbitration_id, msg.data, older) == mac:
            return "replay", None
        return "mac", None

    def _seal(self, session: _Session, msg: can.Message, fv: int) -> can.Message:
        mac = 0 if session.mac is None else self._tag(session, msg.arbitration_id, msg.data, fv)
        return self.codec.seal(msg, fv, mac)

    def _handshake_frame(self, arbitration_id: int, nonce: int, bound: int) -> can.Message:
        name = self.codec.name_of(arbitration_id)
        assert name is not None, "the challenge and sync IDs come from the DBC"
        cls = self.codec.spec(name).cls
        field = cls._fields[0]
        msg = self.codec.encode(cls(**{field: nonce,
                                       "counter": self._counters[arbitration_id].next()}))
        return self.codec.seal(msg, 0, self._sync_tag(arbitration_id, nonce, bound))

    def _new_session(self, challenge: int, value: int, now_s: float) -> _Session:
        assert self.key is not None, "sessions only with a key"
        self.previous = self.current
        self.current = _Session(Mac(self.key.session_key(challenge, value)), challenge, value)
        self.sessions += 1
        self.last_verified_s = now_s  # alive until its first frames are due
        logger.info("SecOC session %d at t=%.3f s", self.sessions, now_s)
        return self.current

    def summary(self) -> dict[str, Any]:
        return {"authenticated": self.authenticated,
                "key_origin": None if self.key is None else self.key.origin,
                "key_check_value": None if self.key is None else self.key.check_value,
                "sessions": self.sessions, "verified": self.verified,
                "refused": dict(self.refused)}


class ControllerSecurity(LinkSecurity):
    """The controller end: challenges, state authenticators in, commands and heartbeats sealed."""

    def __init__(self, codec: Codec, key: SecOcKey | None, port: Any,
                 config: SecOcConfig | None = None,
                 random: Callable[[], int] | None = None) -> None:
        super().__init__(codec, key, port, config, random)
        self.challenge: int | None = None
        self._challenge_used = False
        self._retired: list[int] = []  # challenges that gave a session (the last few)
        self._next_challenge_s: float | None = None
        self._rechallenge = False  # the vehicle end said "no session" while ours was dead
        self.challenges_sent = 0
        self.hellos = 0
        self.sample_fv: int | None = None  # FV of the newest verified sample (this session)
        self._sent: dict[int, int] = {}  # command ID -> last FV sent (this session)
        self.commands_held_back = 0  # no sample to bind to, or a 5th send in one sample

    def tick(self, now_s: float) -> None:
        """Challenge until there is a session (every ``sync_period_s``), and
        again, with a new challenge, once the vehicle end says it has none
        while ours is dead (it restarted). A vehicle end that is only silent
        (or withholds its samples, as a gateway does until the car's state is
        valid) keeps its session: no new challenge for that."""
        if self.key is None or self.alive(now_s):
            return
        if self.current is not None and not self._rechallenge:
            return
        if self._next_challenge_s is not None and now_s < self._next_challenge_s - 1e-9:
            return
        if self.challenge is None or self._challenge_used:
            self.challenge, self._challenge_used = _nonce(self._random), False
        if self.port.send(self._handshake_frame(self.challenge_id, self.challenge, 0), now_s):
            self.challenges_sent += 1
        self._next_challenge_s = now_s + self.config.sync_period_s

    def on_sync(self, frame: Any, msg: can.Message, now_s: float) -> None:
        if self.key is None:
            return
        value = frame.session
        _, mac = self.codec.secoc_fields(msg.arbitration_id, msg.data)
        if value == 0:  # the vehicle end has no session: challenge again if ours is dead
            if mac != self._sync_tag(self.sync_id, 0, 0):
                self.refuse("sync_mac", msg, now_s)
                return
            self.hellos += 1
            if not self.alive(now_s) and self._challenge_used and not self._rechallenge:
                self._rechallenge = True
                self._next_challenge_s = None
            return
        if self.challenge is None or mac != self._sync_tag(self.sync_id, value, self.challenge):
            stale = any(mac == self._sync_tag(self.sync_id, value, c) for c in self._retired)
            self.refuse("stale_sync" if stale else "sync_mac", msg, now_s)
            return
        current = self.current
        if self._challenge_used:
            if current is not None and current.value == value:
                return  # the same answer again
            self.refuse("stale_sync", msg, now_s, "a second session for one challenge")
            return
        self._challenge_used = True
        self._retired = ([*self._retired, self.challenge])[-8:]
        self._new_session(self.challenge, value, now_s)
        self.sample_fv = None
        self._sent = {}
        self._next_challenge_s = None
        self._rechallenge = False

    # ------------------------------------------------------------ state in
    def verify_sample(self, auth: can.Message, candidates: Sequence[Sequence[can.Message]],
                      now_s: float) -> tuple[int, tuple[can.Message, ...]] | None:
        """The sample's FV and the authentic frames the authenticator verifies
        (one per state message, from ``candidates``), or None (refused, counted)."""
        session = self.current
        if session is None:
            self.refuse("no_session", auth, now_s)
            return None
        fv_t, mac = self.codec.secoc_fields(self.auth_id, auth.data)
        bits = self.fv_bits[self.auth_id]
        newer, older = freshness_candidates(session.rx_last.get(self.auth_id), fv_t, bits)
        combos = list(itertools.product(*candidates))
        for combo in combos:
            if self._collection_tag(session, auth, combo, newer) == mac:
                session.rx_last[self.auth_id] = newer
                self._verified(now_s)
                return newer, combo
        if older is not None and any(self._collection_tag(session, auth, c, older) == mac
                                     for c in combos):
            self.refuse("replay", auth, now_s)
            return None
        previous = self.previous
        if previous is not None and previous.mac is not None:
            p_newer, p_older = freshness_candidates(previous.rx_last.get(self.auth_id), fv_t,
                                                    bits)
            if any(self._collection_tag(previous, auth, c, fv) == mac
                   for c in combos for fv in (p_newer, p_older) if fv is not None):
                self.refuse("previous_session", auth, now_s)
                return None
        self.refuse("mac", auth, now_s)
        return None

    def _collection_tag(self, session: _Session, auth: can.Message,
                        parts: Sequence[can.Message], fv: int) -> int:
        data = bytearray(self.auth_id.to_bytes(2, "big"))
        for part in parts:
            data += part.arbitration_id.to_bytes(2, "big")
            data += self.codec.mac_payload(part.arbitration_id, part.data)
        data += self.codec.mac_payload(self.auth_id, auth.data) + fv.to_bytes(8, "big")
        assert session.mac is not None, "a MAC only in an authenticated session"
        return session.mac.tag(bytes(data), self.mac_bits[self.auth_id])

    # ------------------------------------------------------------ tx
    def seal_heartbeat(self, msg: can.Message) -> bool:
        """Seal a heartbeat (False: no session, not sent)."""
        if self.key is None:
            return True
        session = self.current
        if session is None:
            return False
        fv = session.tx_next.get(msg.arbitration_id, 0)
        session.tx_next[msg.arbitration_id] = fv + 1
        self._seal(session, msg, fv)
        return True

    def seal_command(self, msg: can.Message) -> bool:
        """Seal a command bound to the newest verified sample (False: held back)."""
        if self.key is None:
            return True
        session = self.current
        if session is None or self.sample_fv is None:
            self.commands_held_back += 1
            return False
        base = SUBS_PER_SAMPLE * self.sample_fv
        last = self._sent.get(msg.arbitration_id)
        fv = base if last is None or last < base else last + 1
        if fv >= base + SUBS_PER_SAMPLE:
            self.commands_held_back += 1  # a 5th send from one sample: wait for the next
            return False
        self._sent[msg.arbitration_id] = fv
        self._seal(session, msg, fv)
        return True

    def summary(self) -> dict[str, Any]:
        return {**super().summary(), "challenges_sent": self.challenges_sent,
                "hellos": self.hellos, "commands_held_back": self.commands_held_back}


class VehicleSecurity(LinkSecurity):
    """The vehicle end: answers challenges, checks commands and heartbeats, seals the state."""

    def __init__(self, codec: Codec, key: SecOcKey | None, port: Any,
                 config: SecOcConfig | None = None,
                 random: Callable[[], int] | None = None, max_age_s: float = 0.03) -> None:
        super().__init__(codec, key, port, config, random)
        self.max_age_s = max_age_s
        self._next_hello_s: float | None = None
        self.syncs_sent = 0
        self.worst_age_s = 0.0  # the oldest command accepted [s]
        self.samples_sealed = 0  # state samples sent with their authenticator
        self.samples_without_session = 0  # sent before any session: no authenticator

    def tick(self, now_s: float) -> None:
        """Without a session: "no session" every ``sync_period_s``."""
        if self.key is None or self.current is not None:
            return
        if self._next_hello_s is not None and now_s < self._next_hello_s - 1e-9:
            return
        if self.port.send(self._handshake_frame(self.sync_id, 0, 0), now_s):
            self.syncs_sent += 1
        self._next_hello_s = now_s + self.config.sync_period_s

    def on_challenge(self, frame: Any, msg: can.Message, now_s: float) -> None:
        if self.key is None:
            return
        challenge = frame.challenge
        _, mac = self.codec.secoc_fields(msg.arbitration_id, msg.data)
        if challenge == 0 or mac != self._sync_tag(self.challenge_id, challenge, 0):
            self.refuse("sync_mac", msg, now_s)
            return
        current = self.current
        if current is None or current.challenge != challenge:
            if self.alive(now_s):
                self.refuse("sync_refused", msg, now_s, "the session is alive")
                return
            current = self._new_session(challenge, _nonce(self._random), now_s)
        if self.port.send(self._handshake_frame(self.sync_id, current.value, challenge), now_s):
            self.syncs_sent += 1

    def verify_heartbeat(self, msg: can.Message, now_s: float) -> bool:
        if self.key is None:
            return True
        session = self.current
        if session is None:
            self.refuse("no_session", msg, now_s)
            return False
        verdict, fv = self._check_counter(session, msg)
        if verdict == "ok" and fv is not None:
            session.rx_last[msg.arbitration_id] = fv
            self._verified(now_s)
            return True
        if verdict == "mac" and self.previous is not None \
                and self._check_counter(self.previous, msg)[0] != "mac":
            verdict = "previous_session"
        self.refuse(verdict, msg, now_s)
        return False

    def _command_fv(self, session: _Session, msg: can.Message, windows: int
                    ) -> tuple[int, int] | None:
        """(full FV, sample count) of a command the session's key verifies, or None."""
        fv_t, mac = self.codec.secoc_fields(msg.arbitration_id, msg.data)
        ref_low, sub = fv_t // SUBS_PER_SAMPLE, fv_t % SUBS_PER_SAMPLE
        span = (1 << self.fv_bits[msg.arbitration_id]) // SUBS_PER_SAMPLE
        newest = session.sample_fv - 1
        if newest < 0:
            return None
        ref = newest - (newest - ref_low) % span
        for _ in range(windows):
            if ref < 0:
                return None
            fv = SUBS_PER_SAMPLE * ref + sub
            if session.mac is None or self._tag(session, msg.arbitration_id, msg.data, fv) == mac:
                return fv, ref
            ref -= span
        return None

    def verify_command(self, msg: can.Message, now_s: float) -> bool:
        """Authentic, fresh and bound to a sample at most ``max_age_s`` old."""
        if self.key is None:
            return True
        session = self.current
        if session is None:
            self.refuse("no_session", msg, now_s)
            return False
        found = self._command_fv(session, msg, OLDER_WINDOWS)
        if found is None:
            cause = "mac"
            if self.previous is not None and self.previous.mac is not None and \
                    self._command_fv(self.previous, msg, OLDER_WINDOWS) is not None:
                cause = "previous_session"
            self.refuse(cause, msg, now_s)
            return False
        fv, ref = found
        if fv <= session.rx_last.get(msg.arbitration_id, -1):
            self.refuse("replay", msg, now_s)
            return False
        age = now_s - session.sample_times[ref % SAMPLE_RING]
        if not age <= self.max_age_s + 1e-9:
            self.refuse("expired", msg, now_s, f"{age * 1e3:.1f} ms after its sample")
            return False
        self.worst_age_s = max(self.worst_age_s, age)
        session.rx_last[msg.arbitration_id] = fv
        self._verified(now_s)
        return True

    def seal_sample(self, parts: Sequence[can.Message], auth: can.Message | None,
                    now_s: float) -> can.Message | None:
        """Count the sample (its send time binds the commands computed from it)
        and seal its authenticator; None: nothing to send besides ``parts``."""
        session = self.current
        if session is None or session.mac is None:
            if self.key is not None:
                self.samples_without_session += 1  # before the controller's challenge
            return None
        fv = session.sample_fv
        session.sample_times[fv % SAMPLE_RING] = now_s
        session.sample_fv = fv + 1
        if auth is None:
            return None
        data = bytearray(self.auth_id.to_bytes(2, "big"))
        for part in parts:
            data += part.arbitration_id.to_bytes(2, "big")
            data += self.codec.mac_payload(part.arbitration_id, part.data)
        data += self.codec.mac_payload(self.auth_id, auth.data) + fv.to_bytes(8, "big")
        self.samples_sealed += 1
        return self.codec.seal(auth, fv, session.mac.tag(bytes(data),
                                                         self.mac_bits[self.auth_id]))

    def summary(self) -> dict[str, Any]:
        return {**super().summary(), "syncs_sent": self.syncs_sent,
                "samples_sealed": self.samples_sealed,
                "samples_without_session": self.samples_without_session,
                "max_age_ms": self.max_age_s * 1e3,
                "worst_accepted_age_ms": self.worst_age_s * 1e3}
