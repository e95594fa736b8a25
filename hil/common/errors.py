"""The errors the ``hil`` command reports: one line by default (the traceback
with ``--debug``), each with the exit status it ends the command with.

Every error class of the project that can reach a user derives from one of
these (beside its builtin base, so ``except ValueError`` keeps working); the
one handler is in :func:`hil.cli.app.main`.

Exit statuses (also in the README):

=== ==========================================================================
0   done, and the run reached its purpose
1   failed: bad input file, a run that did not reach its purpose (a controller
    fault, diverged, no state sample), an internal error
2   usage: bad options or values
3   refused by a safety rule (commands on a real bus without ``--arm``, ...)
    or a check against a reference failed (``hil busload --canbusload``)
130 interrupted (SIGINT/SIGTERM); the run folder is complete
=== ==========================================================================
"""
from __future__ import annotations

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_REFUSED = 3
EXIT_INTERRUPTED = 130


class HilError(Exception):
    """An error the command reports in one line, ending with ``exit_status``."""

    exit_status = EXIT_FAILED


class UsageError(HilError, ValueError):
    """Bad options or values (exit 2)."""

    exit_status = EXIT_USAGE


class InputError(HilError, ValueError):
    """An input (file, log, spec, payload) that cannot be used (exit 1)."""

    exit_status = EXIT_FAILED


class RefusedError(HilError):
    """A safety rule refuses what was asked (exit 3)."""

    exit_status = EXIT_REFUSED


class RunFailedError(HilError, RuntimeError):
    """A run that did not reach its purpose (exit 1)."""

    exit_status = EXIT_FAILED


def interrupted(exc: BaseException) -> bool:
    """A KeyboardInterrupt, or an error Python raised because of one (a Ctrl-C
    while a class is created comes out as RuntimeError("Error calling
    __set_name__ ...") with the interrupt as its cause)."""
    seen: set[int] = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__  # type: ignore[assignment]
    return False
