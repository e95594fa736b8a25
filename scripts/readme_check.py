"""Runs the README's commands, in order, as a user on a clean clone would.

Reads every fenced ``sh`` block of README.md; a command is a line (a trailing
backslash joins the next) that is not a comment. Every command runs with the
repository as its working directory and ``.venv/bin`` first on PATH, and must
exit 0, unless its comment carries a tag:

``[hardware]``  needs SocketCAN, a real car, root or the test VM: not run here
                (the hil tier runs what it can of it);
``[long]``      minutes or more (benchmarks, soaks): not run here;
``[ci]``        is the CI itself (``scripts/test.sh``): not run from inside it;
``[your file]`` names a file the user brings: not run;
``[deliberately]`` rewrites tracked files (the goldens): never run by a check;
``[exit N]``    run, and exit status N is the documented outcome.

A block after a line ``<!-- readme-check: together -->`` is one sequence of
terminals: its commands start together (in order) and each must end as said.
A command that runs until Ctrl-C (``hil router``, ``hil monitor``, ``hil
foxglove``, ``hil bridge`` without ``--replay``, ``hil busload --live``) gets
``--duration`` appended when it has none (``SERVER_S``; the README says so).

A failing command is named with its README line number; the check goes on
with the rest (later commands may need it, so their failures follow) and ends
non-zero. ``--list`` prints what would run and what is skipped, and why.

    .venv/bin/python scripts/readme_check.py            # what scripts/test.sh runs
    .venv/bin/python scripts/readme_check.py --list
"""
from __future__ import annotations

import argparse
import os
import re
import shlex
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SKIP_TAGS = {"hardware": "needs SocketCAN, a real car, root or the test VM",
             "long": "takes minutes or more",
             "ci": "is the CI itself",
             "your file": "names a file the user brings",
             "deliberately": "rewrites tracked files; only ever run deliberately"}
TOGETHER = "<!-- readme-check: together -->"
SERVER_S = 30.0  # --duration given to a command that would run until Ctrl-C [s]
TIMEOUT_S = 900.0  # longest any one command may take [s]
#: outputs the README's commands write into the repository (refused if present:
#: the check is the user's first run on a clean clone)
OUTPUTS = ("runs",)


@dataclass
class Command:
    line: int  # README line number of its first line
    text: str  # the command (continuations joined), without its comment
    comment: str = ""
    together: int | None = None  # index of its "together" block
    tags: list[str] = field(default_factory=list)

    @property
    def skip_reason(self) -> str | None:
        for tag in self.tags:
            if tag in SKIP_TAGS:
                return f"[{tag}] {SKIP_TAGS[tag]}"
        return None

    @property
    def expected_status(self) -> int:
        for tag in self.tags:
            match = re.fullmatch(r"exit (\d+).*", tag)
            if match:
                return int(match.group(1))
        return 0

    def argv_text(self) -> str:
        """The command as run: a server gets a --duration."""
        words = shlex.split(self.text)
        if is_server(words) and "--duration" not in words:
            return f"{self.text} --duration {SERVER_S:g}"
        return self.text


def is_server(words: list[str]) -> bool:
    """A ``hil`` command that runs until Ctrl-C (it takes --duration)."""
    if len(words) < 2 or Path(words[0]).name != "hil":
        return False
    command = words[1]
    return command in ("router", "monitor", "foxglove") \
        or (command == "bridge" and "--replay" not in words) \
        or (command == "busload" and "--live" in words)


def split_comment(line: str) -> tuple[str, str]:
    """(command, comment) of a shell line: the comment starts at a ``#`` that
    follows a space outside quotes."""
    quote = None
    for k, char in enumerate(line):
        if quote:
            quote = None if char == quote else quote
        elif char in "'\"":
            quote = char
        elif char == "#" and (k == 0 or line[k - 1].isspace()):
            return line[:k].rstrip(), line[k + 1:].strip()
    return line.rstrip(), ""


def read_commands(readme: Path) -> list[Command]:
    """Every command of the README's fenced sh blocks, in order."""
    lines = readme.read_text().splitlines()
    commands: list[Command] = []
    in_block, together, blocks = False, None, 0
    k = 0
    while k < len(lines):
        raw = lines[k]
        if raw.startswith("```"):
            if in_block:
                in_block, together = False, None
            elif raw.strip() in ("```sh", "```bash", "```shell"):
                in_block = True
                blocks += 1
                previous = [line.strip() for line in lines[max(0, k - 2):k]]
                together = blocks if TOGETHER in previous else None
            k += 1
            continue
        if not in_block or not raw.strip() or raw.lstrip().startswith("#"):
            k += 1
            continue
        first = k
        text, comment = split_comment(raw)
        while text.endswith("\\") and k + 1 < len(lines):
            k += 1
            more, more_comment = split_comment(lines[k])
            text = text[:-1].rstrip() + " " + more.strip()
            comment = " ".join(c for c in (comment, more_comment) if c)
        tags = [t.strip() for t in re.findall(r"\[([^\]]+)\]", comment)]
        commands.append(Command(first + 1, text.strip(), comment, together, tags))
        k += 1
    return commands


def environment() -> dict[str, str]:
    env = dict(os.environ)
    env["PATH"] = f"{ROOT / '.venv' / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


def start(command: Command, logs: Path) -> tuple[subprocess.Popen, Path]:
    log = logs / f"line{command.line}.log"
    handle = open(log, "wb")
    process = subprocess.Popen(["bash", "-c", command.argv_text()], cwd=ROOT, env=environment(),
                               stdout=handle, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    handle.close()
    return process, log


def finish(command: Command, process: subprocess.Popen, log: Path, started: float) -> str | None:
    """None if it ended as the README says, else why not."""
    try:
        status = process.wait(timeout=max(1.0, TIMEOUT_S - (time.monotonic() - started)))
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()
        return f"still running after {TIMEOUT_S:.0f} s"
    if status != command.expected_status:
        tail = "\n".join(log.read_text(errors="replace").splitlines()[-15:])
        return f"exit status {status} (expected {command.expected_status}):\n{tail}"
    return None


def run(commands: list[Command], logs: Path) -> list[tuple[Command, str]]:
    failures = []
    k = 0
    while k < len(commands):
        command = commands[k]
        group = [command]
        if command.together is not None:
            while k + 1 < len(commands) and commands[k + 1].together == command.together:
                k += 1
                group.append(commands[k])
        k += 1
        runnable = [c for c in group if c.skip_reason is None]
        for skipped in (c for c in group if c.skip_reason is not None):
            print(f"readme-check: line {skipped.line}: skipped {skipped.skip_reason}: "
                  f"{skipped.text}", file=sys.stderr)
        if not runnable:
            continue
        started = time.monotonic()
        processes = []
        for c in runnable:
            print(f"readme-check: line {c.line}: {c.argv_text()}", file=sys.stderr, flush=True)
            processes.append((c, *start(c, logs)))
            if len(runnable) > 1:
                time.sleep(0.5)  # in the order written (each "in another terminal")
        for c, process, log in processes:
            why = finish(c, process, log, started)
            took = time.monotonic() - started
            if why is None:
                print(f"readme-check: line {c.line}: ok ({took:.1f} s)", file=sys.stderr)
            else:
                print(f"readme-check: line {c.line}: FAILED: {c.text}: {why}", file=sys.stderr)
                failures.append((c, why))
    return failures


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--readme", type=Path, default=ROOT / "README.md", help="the README")
    parser.add_argument("--list", action="store_true",
                        help="print what would run and what is skipped, run nothing")
    args = parser.parse_args(argv)
    commands = read_commands(args.readme)
    if args.list:
        for c in commands:
            what = c.skip_reason or (f"run, exit {c.expected_status}"
                                     + (f", together {c.together}" if c.together else ""))
            print(f"{c.line:4d}  {what:55s}  {c.argv_text()}")
        return 0
    present = [name for name in OUTPUTS if (ROOT / name).exists()]
    if present:
        print(f"readme-check: {', '.join(present)} already exist in {ROOT}: the README's "
              "commands are a first run on a clean clone; move them away", file=sys.stderr)
        return 2
    started = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="readme-check-") as logs:
        failures = run(commands, Path(logs))
    ran = sum(c.skip_reason is None for c in commands)
    print(f"readme-check: {ran} commands run, {len(commands) - ran} skipped, "
          f"{len(failures)} failed, in {time.monotonic() - started:.0f} s", file=sys.stderr)
    for c, why in failures:
        print(f"readme-check: FAILED line {c.line}: {c.text}: {why.splitlines()[0]}",
              file=sys.stderr)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
