"""The Jetson runtime: the fixed-rate closed loop over a serial link to the Mega (or the SIL device).

One cycle (see :mod:`jetson.runtime.control_loop.runner`): read FEEDBACK from the link, estimate the state,
check safety, sample the reference, run the controller of :mod:`jetson.control` unchanged,
turn its torques into PWM duties with the inverse motor model of :mod:`jetson.motor`, send the
COMMAND, log the cycle. See ``jetson/runtime/README.md``.
"""
