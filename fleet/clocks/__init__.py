"""Drivers: one per kind of clock; each runs any set of roles (``shoal.roles``).

- ``discrete``: one process, as fast as the CPU, every role at every step in a fixed
  order: the reference every other run is held to (``shoal sim``).
- ``paced``: each process on the wall clock x rtf (``shoal up --rtf X``): watchable,
  free-running (a vehicle goes on if netem is gone).
- ``lockstep``: several processes, as fast as the slowest (``shoal up --rtf max``):
  netem grants windows of simulation time no longer than the channel's smallest delay;
  every fate and every nav sample equal the discrete run's.

``fleet.clocks.live`` holds what the two live drivers share (the clock's owner and its
followers, heartbeats and ``Stats``, the end of a run). Adding a clock is adding a driver.
"""
