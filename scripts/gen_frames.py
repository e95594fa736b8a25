"""Writes hil/common/frames.py (the typed frame classes) from dbc/hil_vehicle.dbc.

    .venv/bin/python scripts/gen_frames.py [--check]

--check only compares (exit 1 if the file is stale), as the unit test does.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hil.common import codec, framegen, resources

TARGET = Path(framegen.__file__).with_name("frames.py")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true",
                        help="compare only; exit 1 if frames.py is stale (default: write it)")
    args = parser.parse_args()
    text = framegen.render(codec.load_layout(codec.DEFAULT_DBC_PATH), resources.DBC_NAME)
    current = TARGET.read_text(encoding="utf-8") if TARGET.is_file() else None
    if args.check:
        if current != text:
            print(f"{TARGET} is stale against the DBC: run scripts/gen_frames.py", file=sys.stderr)
            return 1
        return 0
    if current != text:
        TARGET.write_text(text, encoding="utf-8")
        print(f"wrote {TARGET}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
