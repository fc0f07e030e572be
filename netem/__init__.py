"""netem — the water between the vehicles: a pure acoustic channel model and its node."""
