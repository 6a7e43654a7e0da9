"""Runtime of the car-like mobile robot: the controller, its nominal model and the fixed-rate loop.

Everything under ``jetson/`` runs on the robot's Jetson (Python >= 3.10, numpy, pyserial).
"""
