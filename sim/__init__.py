"""Simulation: the CLMR plant, the paper's scenarios, the SIL device and a local Realtime Database."""
