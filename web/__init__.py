"""Monitoring: the page (``index.html``, ``js/``) and the workstation tools that read what the robot
reports: the telemetry read-back (:mod:`web.telemetry`, ``clmr telemetry``) and a run's figures
(:mod:`web.run_plots`). Never imported by the robot's runtime; see ``web/README.md``.
"""
