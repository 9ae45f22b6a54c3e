"""The simulated rig: the plant's integration and its sensors; pure but for the rig's state."""
