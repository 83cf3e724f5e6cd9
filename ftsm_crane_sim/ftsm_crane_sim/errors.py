"""The one error type of ftsm_crane_sim: input a user can fix (scenarios, bags, files, options).

Raised by the core; the command-line tool and the node entry points turn it into one line and
exit code 2. A ControlError (from ftsm_crane_control), so one boundary handler covers both.
"""

from __future__ import annotations

from ftsm_crane_control.errors import ControlError

__all__ = ["SimError"]


class SimError(ControlError):
    """Bad input to the simulator package: the message names the value and what would be valid."""
