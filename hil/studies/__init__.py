"""Reproducible studies: tables and figures of the docs, computed from the
offline simulator (``simulation``) and the run engines (``runner``), each a
module with a command line (``python -m studies.<name>``)."""
