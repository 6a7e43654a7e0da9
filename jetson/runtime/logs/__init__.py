"""The run logs: the cycle log (CSV), the MCAP log and its schemas, the run folder, the end-of-run summary
and ``clmr log``.
"""
