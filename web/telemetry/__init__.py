"""Telemetry tools: read the robot's samples back from a Realtime Database (local or Firebase).

``clmr telemetry tail`` prints the live status as it changes; ``clmr telemetry export`` writes a
run's samples to CSV, JSON lines or MCAP (the robot's run-log channels, for Foxglove); ``clmr
telemetry runs`` lists the runs. They use the firebase-admin SDK: service-account credentials
for a real project (a file given with
``--credentials`` or the standard ``GOOGLE_APPLICATION_CREDENTIALS``), none for the local database
(``clmr rtdb``). The database layout is described in ``web/telemetry/README.md``.
"""
