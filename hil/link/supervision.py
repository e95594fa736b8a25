"""Supervision of the controller by the vehicle side of the link (pure; time passed in).

The plant emulator and the vehicle gateway both decide with it whether the
controller's commands may drive the vehicle.

States of :class:`HeartbeatSupervisor` (docs/reliability.md, "Safe state"):

``waiting``  no armed controller yet. Nothing is applied (T = 0 N, δ = 0 rad).
             No armed ``running`` heartbeat within ``never_armed_timeout_s`` of
             the start -> ``safe`` with fault ``never_armed``.
``arming``   an armed ``running`` heartbeat was seen; each command message
             must now deliver one *fresh* value (received after this state was
             entered) before anything is applied. Until then the outputs are
             those of the state it came from (``waiting``: nothing; ``safe``:
             the safe-state outputs). All fresh -> ``active``. No fresh value
             on every command within ``arming_timeout_s`` -> ``safe`` (fault
             ``no_command``); heartbeat lost -> ``safe`` (``heartbeat_lost``).
``active``   commands are applied (zero-order hold of the fresh values).
             -> ``safe`` when no valid heartbeat for ``missed_periods`` periods
             (``heartbeat_lost``) or when a heartbeat says the controller stops
             or faulted (``controller_stopping`` / ``controller_fault``).
``safe``     latched. Commands are ignored and the held values are cleared
             (the node does that on the transition). Released only by the
             re-arm handshake: a heartbeat that is *not* (running and armed)
             seen after entering ``safe``, then one that is -> ``arming``.
             A controller that merely keeps sending "running" never releases it.

What the actuators do in the safe state is the node's own rule (the plant
emulator: ``plant_emulator.safety``; a gateway: its car port's disengage);
this module only decides *when*.
"""
from __future__ import annotations

WAITING = "waiting"
ARMING = "arming"
ACTIVE = "active"
SAFE = "safe"
#: the fault of a safe state the controller asked for (its stop sequence: end of
#: a run, Ctrl-C): the outputs are the same as after a fault, but nothing went wrong
PLANNED_STOP = "controller_stopping"


class HeartbeatSupervisor:
    """Supervises ControllerHeartbeat frames and command freshness; owns the
    latched safe state. ``on_heartbeat``, ``on_command``, ``on_fault`` and
    ``check_timeouts`` return
    the state entered, or None when the state did not change."""

    def __init__(self, start_s: float, heartbeat_period_s: float, missed_periods: int = 3,
                 never_armed_timeout_s: float | None = None,
                 commands: tuple[str, ...] = ("traction", "steering"),
                 arming_timeout_s: float | None = None) -> None:
        if heartbeat_period_s <= 0 or missed_periods < 1:
            raise ValueError("heartbeat period must be > 0 and missed_periods >= 1")
        if not commands:
            raise ValueError("at least one command must be supervised")
        self.timeout_s = heartbeat_period_s * missed_periods  # [s]
        self.never_armed_timeout_s = (self.timeout_s if never_armed_timeout_s is None
                                      else never_armed_timeout_s)  # [s]
        self.arming_timeout_s = (self.timeout_s if arming_timeout_s is None
                                 else arming_timeout_s)  # [s]
        self.commands = tuple(commands)
        self.start_s = start_s
        self.state = WAITING
        self.fault = "none"
        self.last_heartbeat_s: float | None = None
        self.transitions: list[tuple[float, str, str]] = []  # (t, new state, fault)
        self.heartbeats = 0
        self.arming_from = WAITING  # the state ``arming`` was entered from
        self._arming_since_s: float | None = None
        self._fresh: set[str] = set()
        self._seen_not_running_since_safe = False
        self._last_heartbeat_running: bool | None = None

    def _enter(self, now_s: float, state: str, fault: str) -> str:
        if state == ARMING:
            self.arming_from = self.state
            self._arming_since_s = now_s
            self._fresh = set()
        self.state = state
        self.fault = fault
        self.transitions.append((now_s, state, fault))
        if state == SAFE:
            # a controller that was alive but idle when "never_armed" latched
            # arms with its next running heartbeat (that is an arming edge)
            self._seen_not_running_since_safe = (
                fault == "never_armed" and self._last_heartbeat_running is False)
        return state

    @property
    def commands_applied(self) -> bool:
        """True when the held commands drive the actuators."""
        return self.state == ACTIVE

    @property
    def accepts_commands(self) -> bool:
        """True when a received command may be held (``arming`` or ``active``)."""
        return self.state in (ARMING, ACTIVE)

    @property
    def safe_outputs(self) -> bool:
        """True when the actuators follow the safe-state rules (``safe``, or
        ``arming`` after a safe state, until every command is fresh)."""
        return self.state == SAFE or (self.state == ARMING and self.arming_from == SAFE)

    @property
    def safe_state(self) -> bool:
        """The latched safe state as reported on the bus (PlantStatus.SafeState)."""
        return self.safe_outputs

    def on_heartbeat(self, now_s: float, mode: str, armed: bool) -> str | None:
        self.heartbeats += 1
        self.last_heartbeat_s = now_s
        running = mode == "running" and bool(armed)
        self._last_heartbeat_running = running
        if self.state == WAITING:
            return self._enter(now_s, ARMING, "none") if running else None
        if self.state == ARMING:
            if running:
                return None
            if self.arming_from == WAITING:
                return self._enter(now_s, WAITING, "none")
            return self._enter(now_s, SAFE, self._stop_fault(mode))
        if self.state == ACTIVE:
            return None if running else self._enter(now_s, SAFE, self._stop_fault(mode))
        # SAFE: released only by the re-arm edge
        if not running:
            self._seen_not_running_since_safe = True
            return None
        if self._seen_not_running_since_safe:
            return self._enter(now_s, ARMING, "none")
        return None

    @staticmethod
    def _stop_fault(mode: str) -> str:
        return "controller_fault" if mode == "fault" else PLANNED_STOP

    def on_command(self, now_s: float, command: str) -> str | None:
        """A valid command value arrived. In ``arming`` it counts as fresh;
        when every command is fresh the state becomes ``active``."""
        if command not in self.commands:
            raise ValueError(f"unknown command {command!r}; supervised: {self.commands}")
        if self.state != ARMING:
            return None
        self._fresh.add(command)
        if len(self._fresh) == len(self.commands):
            return self._enter(now_s, ACTIVE, "none")
        return None

    def on_fault(self, now_s: float, fault: str) -> str | None:
        """A fault the node found itself (e.g. an invalid command stream) while
        arming or active: the safe state."""
        if self.state in (ARMING, ACTIVE):
            return self._enter(now_s, SAFE, fault)
        return None

    def check_timeouts(self, now_s: float) -> str | None:
        """The time-driven transitions (heartbeat lost, never armed, no command)."""
        if self.state == WAITING and now_s - self.start_s > self.never_armed_timeout_s:
            return self._enter(now_s, SAFE, "never_armed")
        if self.state in (ACTIVE, ARMING) and self.last_heartbeat_s is not None \
                and now_s - self.last_heartbeat_s > self.timeout_s:
            return self._enter(now_s, SAFE, "heartbeat_lost")
        if self.state == ARMING and self._arming_since_s is not None \
                and now_s - self._arming_since_s > self.arming_timeout_s:
            return self._enter(now_s, SAFE, "no_command")
        return None
