"""The runtime's fixed-rate loop: the cycle (:mod:`.runner`), its clock and rates, the state estimate,
the supervisor and arming, actuation, the reference clock, and the assembly of these parts from the config.
"""
