"""Helpers shared by the test folders (not collected as tests: no ``test_*`` module lives here).

- :mod:`tests.support.waiting`: ``wait_for``, the one poll-until-true with one failure behaviour;
- :mod:`tests.support.pty`: a raw pseudo-terminal pair a test writes into as the far end of a port,
  and :class:`~tests.support.pty.ProtocolPeer`, the same pair speaking the protocol (stamped by
  ``protocol.Encoder``);
- :mod:`tests.support.repo_paths`: the checkout, and the environment a subprocess runs its code with.
- :mod:`tests.support.scheduling`: whether this machine allows SCHED_FIFO (what the tests then demand).
- :mod:`tests.support.unit_tier`: what a ``unit`` test may not do (a process, a pty, a socket, a sleep);
- :mod:`tests.support.lateness`: this run's bare timer lateness, which a wall-clock bound adds to its margin.

The forwarder's scripted clock lives in tests/telemetry/forwarder_scenario.py: it runs on MicroPython too.
"""
