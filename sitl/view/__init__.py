"""The live 3D view and the MCAP recordings through the Foxglove SDK (issue 26): the optional ``[view]`` extra.

- :mod:`sitl.view.scene`: pure builders, one vehicle's data at one simulated time in, the SDK's message
  objects out (the frame tree, the scene, the plot values). It is the only module of the project that
  imports the SDK (``foxglove-sdk``), and it does so lazily, on the first message it builds: importing
  it, or computing the plot values and the continuous attitude, needs neither the SDK nor a server.

This package's ``__init__`` imports nothing from the SDK, so ``import sitl.view`` works without
``[view]``; :func:`sdk_available` says whether the SDK can be imported, without importing it.
"""

from __future__ import annotations

import importlib.util

VIEW_EXTRA_HINT = 'the live view and the .mcap recordings need the [view] extra: pip install "tricopter-sitl[view]"'


def sdk_available() -> bool:
    """Is the Foxglove SDK installed? (A look-up only: the SDK is not imported.)"""
    try:
        return importlib.util.find_spec("foxglove") is not None
    except (ImportError, ValueError):
        return False
