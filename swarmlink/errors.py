"""The exception tree of swarmlink.

Every error a user can cause or meet is a subclass of ``SwarmlinkError``, and also of the builtin
exception that means the same thing, so callers may catch either::

    SwarmlinkError(Exception)
      MissionError(SwarmlinkError, ValueError)      bad mission or config file (user-fixable)
        CredentialError(MissionError)               bad credential file (security/credentials.py)
      PeerMessageError(SwarmlinkError, ValueError)  malformed data FROM another agent (remote)
      VehicleLinkError(SwarmlinkError)              the vehicle link failed at run time
        VehicleTimeoutError(VehicleLinkError, TimeoutError)
                                                    no HEARTBEAT / telemetry within timeout_s
      BusConfigError(SwarmlinkError, ValueError)    unusable Zenoh setup (transport/bus_config.py)
      LaunchError(SwarmlinkError)                   a run could not be set up (run_startup.py)
      RunOptionsError(SwarmlinkError, ValueError)   a run's options cannot work (run_options.py)

``BusConfigError``, ``LaunchError`` and ``RunOptionsError`` are defined here and also importable
from the module named beside each (``BusConfigError`` also from ``transport/zenoh_bus.py``,
the last two from ``launcher.py``);
``CredentialError`` is defined in its own.

Local misuse raises; a bad message from a peer is counted and dropped by whoever receives it, and
never propagates out of an agent's loop.
"""

from __future__ import annotations

__all__ = [
    "SwarmlinkError",
    "MissionError",
    "PeerMessageError",
    "VehicleLinkError",
    "VehicleTimeoutError",
    "BusConfigError",
    "LaunchError",
    "RunOptionsError",
]


class SwarmlinkError(Exception):
    """Base class of every error swarmlink raises on purpose."""


class MissionError(SwarmlinkError, ValueError):
    """A mission file is invalid. The message names the file, line, field path, rule and value."""


class PeerMessageError(SwarmlinkError, ValueError):
    """A message from another agent could not be accepted (decode, version, values, sender)."""


class VehicleLinkError(SwarmlinkError):
    """The link to a vehicle failed: refused command, lost telemetry, socket error."""


class VehicleTimeoutError(VehicleLinkError, TimeoutError):
    """A vehicle did not answer (HEARTBEAT, telemetry, command ACK) within the allowed time."""


class BusConfigError(SwarmlinkError, ValueError):
    """The Zenoh setup is unusable: a bad config file, endpoint, mode, key segment or port."""


class LaunchError(SwarmlinkError):
    """The run could not be set up: a port in use, the mock did not come up, no router."""


class RunOptionsError(SwarmlinkError, ValueError):
    """The run's options cannot work for this mission (port ranges); a usage error."""
