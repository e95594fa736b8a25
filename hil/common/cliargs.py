"""Validators for ``argparse`` ``type=``, shared by every ``hil`` subcommand.

A bad value on the command line gives one line on stderr and exit status 2,
never a traceback: each validator raises ``argparse.ArgumentTypeError`` with
a message that says what is allowed, and :class:`OneLineErrorParser` prints
``hil run: error: argument --duration: must be > 0 s, got 0 (see hil run
--help)`` instead of argparse's usage block plus error.

Bounds (the per-command ones are in each ``hil <cmd> --help``; docs/busload.md
and docs/telemetry.md, "Bad input"):

* run time (``--duration`` of run, controller, plant, record, bridge, monitor,
  router; ``hil busload --live --duration``): ``0 < S <= MAX_DURATION_S`` = 10^6 s
  (11.6 days): a soak of days is possible, a typo of 1e9 is refused. Since
  ``float('1e400')`` is ``inf``, absurd values are refused too.
* offline simulation (``hil sim --duration``): ``<= MAX_SIM_DURATION_S`` =
  3600 s: ``hil sim`` keeps every 10 ms sample in memory (about 0.5 MB per
  simulated second, measured over 200 s), so an hour is about 1.8 GB.
* bitrates: integer bit/s, ``1 <= b <= 1,000,000`` (classical CAN's maximum,
  ISO 11898-1); the data-phase bitrate of CAN FD ``<= 16,000,000``.
* probabilities (``hil sim --drop``): ``0 <= p < 1`` (a link that loses every
  frame is no link).
* seeds of random draws (``--seed``, ``--fault-seed``): integers in
  ``[0, MAX_SEED]`` = ``[0, 2^31 - 1]``.
* TCP ports: integers in ``[1, 65535]``; ``[0, 65535]`` where 0 means "any
  free port" (a listening server, e.g. ``hil foxglove --port``).
* local worker processes (``hil sweep --workers``): ``1 <= n <=
  WORKERS_PER_CPU`` (4) x the CPUs this process may run on: each worker is a
  single-threaded, CPU-bound process of its own (imports and memory), so more
  only queue for the same CPUs.
* every float must be finite: ``nan``, ``inf`` and ``1e400`` are refused.

Every validator made by :func:`number` carries ``numeric = True``, so a test
can find every numeric option of a parser.

Pure: no ``can`` or ``zenoh`` imports.
"""
from __future__ import annotations

import argparse
import math
import os
import re
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

MAX_DURATION_S = 1.0e6  # longest run time [s] (11.6 days)
MAX_SIM_DURATION_S = 3600.0  # longest offline simulation [s] (every sample kept in memory)
MAX_BITRATE = 1_000_000  # classical CAN [bit/s]
MAX_DATA_BITRATE = 16_000_000  # CAN FD data phase [bit/s]
MAX_SEED = 2**31 - 1  # largest seed of random draws (a signed 32-bit integer)
MAX_PORT = 65535  # largest TCP port
WORKERS_PER_CPU = 4  # local worker processes per usable CPU, at most


class DefaultsOnceFormatter(argparse.RawDescriptionHelpFormatter):
    """Each option's default shown once in --help: appended as "(default: X)"
    unless the help text already speaks of its default, and never for options
    whose default means "not given" (None, False, an empty list). The
    description is kept as written (its example commands stay on their own
    lines)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if "%(default)" in text or "default" in text.lower() or default is argparse.SUPPRESS \
                or default is None or default is False or default == [] \
                or action.option_strings == [] or isinstance(action, argparse._HelpAction):
            return text
        return f"{text} (default: %(default)s)"


class OneLineErrorParser(argparse.ArgumentParser):
    """argparse, but a usage error is one line: ``prog: error: message (see
    prog --help)`` on stderr, exit status 2 (the usage text is in --help)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _fmt(value: float) -> str:
    if float(value).is_integer() and abs(value) < 1e16:
        return str(int(value))
    return f"{value:g}"


def number(minimum: float | None = None, maximum: float | None = None, *,
           exclusive_minimum: bool = False, exclusive_maximum: bool = False,
           integer: bool = False, unit: str = "",
           name: str | None = None) -> Callable[[str], float | int]:
    """A ``type=`` that parses a finite number (an integer if ``integer``)
    within ``[minimum, maximum]`` (an open end with ``exclusive_minimum`` /
    ``exclusive_maximum``)."""
    suffix = f" {unit}" if unit else ""
    of_unit = f" [{unit}]" if unit else ""

    def parse(text: str) -> float | int:
        try:
            value: float | int = int(text, 10) if integer else float(text)
        except ValueError:
            kind = "an integer" if integer else "a number"
            raise argparse.ArgumentTypeError(
                f"must be {kind}{of_unit}, got {text!r}") from None
        if not integer and not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"must be a finite number{of_unit}, got {text!r}")
        low_ok = minimum is None or (value > minimum if exclusive_minimum else value >= minimum)
        high_ok = maximum is None or (value < maximum if exclusive_maximum else value <= maximum)
        if not (low_ok and high_ok):
            if minimum is not None and maximum is not None:
                opening = "(" if exclusive_minimum else "["
                closing = ")" if exclusive_maximum else "]"
                allowed = f"in {opening}{_fmt(minimum)}, {_fmt(maximum)}{closing}{suffix}"
            elif minimum is not None:
                allowed = f"{'>' if exclusive_minimum else '>='} {_fmt(minimum)}{suffix}"
            else:
                below = "<" if exclusive_maximum else "<="
                allowed = f"{below} {_fmt(maximum)}{suffix}"  # type: ignore[arg-type]
            raise argparse.ArgumentTypeError(f"must be {allowed}, got {text}")
        return value

    parse.__name__ = name or ("integer" if integer else "number")
    parse.numeric = True  # type: ignore[attr-defined]
    return parse


def ins_noise(text: str) -> tuple[float, float]:
    """``--ins POS_M,HEADING_RAD``: the 1σ errors of an INS's fixes, each > 0
    and at most 10 m / 1 rad."""
    parts = text.split(",")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(
            f"must be POS_M,HEADING_RAD (two numbers, e.g. 0.01,0.003), got {text!r}")
    position = number(0.0, 10.0, exclusive_minimum=True, unit="m")(parts[0].strip())
    heading = number(0.0, 1.0, exclusive_minimum=True, unit="rad")(parts[1].strip())
    return float(position), float(heading)


def duration(maximum: float = MAX_DURATION_S) -> Callable[[str], float]:
    """Seconds in ``(0, maximum]``."""
    return number(0.0, maximum, exclusive_minimum=True, unit="s",
                  name="duration")


def positive(maximum: float | None = None, unit: str = "") -> Callable[[str], float]:
    """A finite number > 0 (and <= ``maximum``)."""
    return number(0.0, maximum, exclusive_minimum=True, unit=unit)


def non_negative(maximum: float | None = None, unit: str = "") -> Callable[[str], float]:
    return number(0.0, maximum, unit=unit)


def finite(minimum: float | None = None, maximum: float | None = None,
           unit: str = "") -> Callable[[str], float]:
    return number(minimum, maximum, unit=unit)


def integer(minimum: int | None = None, maximum: int | None = None,
            unit: str = "") -> Callable[[str], int]:
    return number(minimum, maximum, integer=True, unit=unit)  # type: ignore[return-value]


def probability() -> Callable[[str], float]:
    """A probability in ``[0, 1)``."""
    return number(0.0, 1.0, exclusive_maximum=True,
                  name="probability")


def port(*, allow_any: bool = False) -> Callable[[str], int]:
    """A TCP port in ``[1, 65535]``; ``[0, 65535]`` with ``allow_any`` (0:
    the operating system picks a free port)."""
    return number(0 if allow_any else 1, MAX_PORT, integer=True,  # type: ignore[return-value]
                  name="port")


def usable_cpus() -> int:
    """How many CPUs this process may run on (its affinity mask)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def max_workers() -> int:
    """The most local worker processes: ``WORKERS_PER_CPU x usable_cpus()``."""
    return WORKERS_PER_CPU * usable_cpus()


def workers() -> Callable[[str], int]:
    """A count of local worker processes: ``[1, max_workers()]``."""
    return number(1, max_workers(), integer=True, name="workers")  # type: ignore[return-value]


#: ``--seed``, ``--fault-seed``: an integer in [0, 2^31 - 1]
seed = integer(0, MAX_SEED)
seed.__name__ = "seed"
#: ``--bitrate``: integer bit/s in [1, 1,000,000]
bitrate = integer(1, MAX_BITRATE, unit="bit/s")
bitrate.__name__ = "bitrate"
#: ``--data-bitrate`` (CAN FD data phase): integer bit/s in [1, 16,000,000]
data_bitrate = integer(1, MAX_DATA_BITRATE, unit="bit/s")
data_bitrate.__name__ = "data_bitrate"


# ------------------------------------------------------------------- paths
def _nearest_existing(path: Path) -> Path:
    probe = path
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    return probe


def _probe(directory: Path, text: str) -> None:
    """Create and remove a file in ``directory``: the only test that holds for
    root, read-only mounts and pseudo file systems (os.access does not)."""
    try:
        fd, name = tempfile.mkstemp(prefix=".hil-write-test-", dir=directory)
    except OSError as exc:
        raise argparse.ArgumentTypeError(
            f"cannot write {text!r}: no file can be created in {str(directory)!r} "
            f"({exc.strerror or exc})") from None
    os.close(fd)
    os.unlink(name)


def _check_creatable(path: Path, text: str) -> None:
    """The folders up to ``path`` can be created: the nearest existing
    ancestor is a directory we can write in."""
    anchor = _nearest_existing(path.parent if not path.exists() else path)
    if not anchor.is_dir():
        raise argparse.ArgumentTypeError(
            f"cannot create {text!r}: {str(anchor)!r} is not a directory")
    _probe(anchor, text)


def writable_file(text: str) -> Path:
    """A file this process can write (create, with missing parent folders)."""
    if not text:
        raise argparse.ArgumentTypeError("must be a file name, got ''")
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} is a directory, not a file")
    if path.exists():
        try:
            with open(path, "ab"):  # opens for writing without changing it
                pass
        except OSError as exc:
            raise argparse.ArgumentTypeError(
                f"cannot write {text!r}: {exc.strerror or exc}") from None
        return path
    _check_creatable(path, text)
    return path


def writable_dir(text: str) -> Path:
    """A folder this process can write into (created later if missing)."""
    if not text:
        raise argparse.ArgumentTypeError("must be a folder name, got ''")
    path = Path(text)
    if path.exists():
        if not path.is_dir():
            raise argparse.ArgumentTypeError(f"{text!r} exists and is not a directory")
        _probe(path, text)
        return path
    _check_creatable(path, text)
    return path


def readable_file(text: str) -> Path:
    """An existing regular file this process can read."""
    path = Path(text)
    if not path.exists():
        raise argparse.ArgumentTypeError(f"{text!r} does not exist")
    if not path.is_file():
        raise argparse.ArgumentTypeError(f"{text!r} is not a regular file")
    if not os.access(path, os.R_OK):
        raise argparse.ArgumentTypeError(f"{text!r} is not readable")
    return path


def output_file(suffix: str):
    """``type=`` of an output file option: a file this process can write whose
    name ends in ``suffix`` (so it is never a bus log, a CSV or a summary of a
    run folder); checked when the options are parsed, before anything runs."""
    def parse(text: str) -> Path:
        path = writable_file(text)
        if path.suffix.lower() != suffix:
            raise argparse.ArgumentTypeError(f"{text!r}: the file name must end in {suffix}")
        return path

    parse.__name__ = f"{suffix.lstrip('.')} file"
    return parse


def refuse_existing(path: Path | None, force: bool, option: str) -> str | None:
    """Why writing ``path`` is refused (it exists and ``--force`` was not given), or None."""
    if path is not None and path.exists() and not force:
        return (f"{option} {path} exists; choose another file or pass --force to replace it")
    return None


writable_file.__name__ = "file"
writable_dir.__name__ = "folder"
readable_file.__name__ = "file"


# ------------------------------------------------------ NAME=VALUE overrides
_NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def override(text: str) -> str:
    """``NAME=VALUE`` (``--param``, ``--model-param``): NAME an identifier,
    a numeric VALUE finite. Returned unchanged (the command parses it)."""
    name, sep, value = text.partition("=")
    if not sep or not _NAME_RE.match(name.strip()):
        raise argparse.ArgumentTypeError(f"must be NAME=VALUE, got {text!r}")
    stripped = value.strip()
    try:
        number_value = float(stripped)
    except ValueError:
        return text  # not a number (true/false, a word): the command decides
    if not math.isfinite(number_value):
        raise argparse.ArgumentTypeError(f"{name.strip()} must be a finite number, got {value!r}")
    return text


override.__name__ = "NAME=VALUE"




def add_rt_priority(parser: argparse.ArgumentParser) -> None:
    """``--rt-priority``: a real-time node's loop under SCHED_FIFO (applied by
    :func:`hil.common.process.set_realtime_priority` after the start-up)."""
    parser.add_argument("--rt-priority", type=integer(0, 99), default=0,
                        help="run the loop under SCHED_FIFO at this priority (1-99, needs "
                             "root/CAP_SYS_NICE; 0 = default scheduler)")


def cpu_list(text: str) -> tuple[int, ...]:
    """``--cpus``: CPU numbers like ``1`` or ``0,1``, each one this process may
    run on (an affinity outside the mask would be refused by
    ``sched_setaffinity`` only once the loop has started)."""
    import os

    try:
        cpus = tuple(int(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"CPU list like 1 or 0,1 expected, got {text!r}") from None
    if not cpus or any(cpu < 0 for cpu in cpus):
        raise argparse.ArgumentTypeError(f"CPU numbers must be >= 0, got {text!r}")
    allowed = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    if allowed is not None and not set(cpus) <= allowed:
        outside = ",".join(str(cpu) for cpu in sorted(set(cpus) - allowed))
        raise argparse.ArgumentTypeError(
            f"CPU {outside} is not one this process may run on "
            f"({','.join(str(cpu) for cpu in sorted(allowed))}), got {text!r}")
    return cpus


cpu_list.__name__ = "CPU list"


def set_type(parser: argparse.ArgumentParser, dest: str, type_: Callable[[str], object]) -> None:
    """Replace the ``type=`` of the option stored in ``dest`` (an option
    another library added, e.g. python-can's ``--bitrate``)."""
    for action in parser._actions:  # noqa: SLF001 - argparse has no public accessor
        if action.dest == dest:
            action.type = type_
            return
    raise KeyError(f"parser has no option with dest {dest!r}")


def rename_option(parser: argparse.ArgumentParser, old: str, new: str) -> argparse.Action:
    """Give the option ``old`` (added by another library, e.g. python-can's
    ``--timing``) the name ``new``; dest, type and help stay. Returns it."""
    action = parser._option_string_actions.pop(old)  # noqa: SLF001 - no public way
    action.option_strings = [new if s == old else s for s in action.option_strings]
    if action.help:  # its own examples name it too
        action.help = re.sub(rf"(?<![\w-]){re.escape(old)}(?![\w-])", new, action.help)
    parser._option_string_actions[new] = action  # noqa: SLF001
    return action


def add_deprecated_alias(parser: argparse.ArgumentParser, old: str, new: str,
                         also: Callable[[argparse.Namespace], None] | None = None) -> None:
    """A hidden ``old`` spelling of the option ``new``: it does what ``new``
    does (same dest, type, choices, arguments) and prints one line on stderr
    saying so. ``also(namespace)``: what else the old spelling meant (e.g.
    ``hil busload --listen CHANNEL`` also turned the live mode on)."""
    import sys

    target = parser._option_string_actions[new]  # noqa: SLF001 - no public way

    class DeprecatedAlias(argparse.Action):
        def __call__(self, parser_: argparse.ArgumentParser, namespace: argparse.Namespace,
                     values, option_string: str | None = None) -> None:
            # the CLI's own message: a terminal line, not a log record
            print(f"{parser_.prog}: {old} is deprecated, use {new}", file=sys.stderr)  # noqa: T201
            target(parser_, namespace, values, new)
            if also is not None:
                also(namespace)

    typed: dict[str, Any] = {} if target.type is None else {"type": target.type}
    parser.add_argument(old, dest=target.dest, nargs=target.nargs, **typed,
                        choices=target.choices, metavar=target.metavar,
                        default=argparse.SUPPRESS, help=argparse.SUPPRESS,
                        action=DeprecatedAlias)
