"""Implementations of the ``mimic`` sub-commands (see ``services.cli``)."""
