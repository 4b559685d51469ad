"""The connection of a simulated device: a flag, as there is no link to open.

:class:`FlagConnection` gives the ``connect``/``disconnect``/``is_connected`` of
:class:`drivers.base.Device` to the virtual-time devices (``sim_backends.cell``'s robot,
tracker and buttons, ``sim_backends.charuco_render``'s arm). Put it first in the bases so its
methods satisfy the abstract ones; a device that can refuse a connection (fault injection)
overrides ``connect``. The class sets ``self._connected = False`` in its ``__init__``.
"""

from __future__ import annotations


class FlagConnection:
    """connect/disconnect only set ``self._connected``; reads report it."""

    _connected: bool

    def connect(self) -> None:
        self._connected = True

    def disconnect(self) -> None:
        self._connected = False

    @property
    def is_connected(self) -> bool:
        return self._connected
