"""The one error type of ftsm_crane_bridge: settings or input a user can fix.

Raised by the core; the node and the virtual MCU's command line turn it into one line and exit
code 2. A ControlError (from ftsm_crane_control), so one boundary handler covers both.
"""

from __future__ import annotations

from ftsm_crane_control.errors import ControlError

__all__ = ["BridgeError"]


class BridgeError(ControlError):
    """Bad input to the bridge package: the message names the value and what would be valid."""
