"""A PX4 multicopter stand-in on MAVLink 2 with simple kinematics (issue 3).

``mock_vehicle.model`` is the pure kinematics and flight-mode model; ``mock_vehicle.server``
the MAVLink front end over UDP; ``python -m mock_vehicle`` / ``mock-vehicle`` the command line.
It imports nothing from ``swarmlink`` on purpose: it is the independent peer the tests fly.
"""

from __future__ import annotations

from mock_vehicle.model import Kinematics, VehicleState, initial_state, step
from mock_vehicle.server import MockServer, MockVehicle, ServerConfig

__all__ = ["Kinematics", "MockServer", "MockVehicle", "ServerConfig", "VehicleState", "initial_state", "step"]
