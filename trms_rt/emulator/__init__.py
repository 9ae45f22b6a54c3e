"""The emulated TRMS and its CAN I/O node, apart from the controller.

:mod:`~trms_rt.emulator.node` is the node and the rig (``trms-rt emulate``),
:mod:`~trms_rt.emulator.faults` what it injects, :mod:`~trms_rt.emulator.hub` the loopback CAN
hub for machines without vcan (``trms-rt hub``), and :mod:`~trms_rt.emulator.launcher` starts
both as processes for ``trms-rt hil``. The controller never imports this package: the two
share nothing but a python-can bus.
"""
