"""The ``hil`` command line: :func:`main` and one module per subcommand."""
from hil.cli.app import main

__all__ = ["main"]
