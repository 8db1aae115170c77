"""Exceptions shared across the command line."""


class UsageError(Exception):
    """A user mistake detected after argument parsing (exit code 2)."""
