"""Hardware-in-the-loop: the TRMS plant emulator acting as the CAN I/O node, and a loopback hub.

Separate processes from the controller; they share nothing but a python-can bus.
"""
