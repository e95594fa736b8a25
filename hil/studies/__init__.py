"""Reproducible studies: tables and figures of the docs, computed from the
offline simulator (``simulation``) and the run engines (``runner``), each a
module whose command line is ``hil study NAME``)."""
