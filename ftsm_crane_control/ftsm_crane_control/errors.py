"""The one error type of ftsm_crane_control: input a user can fix (parameters, files, values).

Raised by the core; only the command-line tool and the node entry points turn it into one line
and exit code 2. It derives from ValueError so callers that validate by catching ValueError keep
working; any other exception is a bug and stays a traceback. The simulator's and the bridge's
error types derive from it, so one `except ControlError` at a boundary covers all three packages.
"""

from __future__ import annotations

__all__ = ["ControlError"]


class ControlError(ValueError):
    """Bad input to the controller package: the message names the value and what would be valid."""
