"""The fixed-rate loop and the trials it runs: timing, real-time setup, homing, safe stops."""
