"""On-blocks bring-up tools: calibration, the bench checklist, jog."""
