"""Exceptions shared across the command line."""

from fleetbase.errors import UserError


class UsageError(UserError):
    """A user mistake detected after argument parsing (exit code 2)."""
