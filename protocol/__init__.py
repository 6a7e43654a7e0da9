"""Wire protocol shared by the Jetson runtime, the Mega firmware, the ESP32 and the SIL device."""
