"""Hardware-in-the-loop tooling of this repository (not installed): the test harness, the soak, and
the vcan / SocketCAN-VM scripts. The emulator itself is :mod:`trms_rt.emulator`."""
