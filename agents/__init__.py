"""agents — one vehicle: 6-DOF dynamics, path following, coordination, the agent node."""
