"""Typed Python client of the fractune daemon.

>>> import fractune_client as ft
>>> c = ft.connect(prefix="fractune")          # doctest: +SKIP
>>> c.status("servo")[0].measurement            # doctest: +SKIP
"""

from .client import (
    AxisStatus,
    Client,
    GatewayClient,
    Sample,
    SharedMemoryClient,
    TuneResult,
    Watch,
    connect,
)
from .errors import (
    AccessDenied,
    Busy,
    Failed,
    FractuneError,
    Invalid,
    NoDaemon,
    Nothing,
    NothingStaged,
    NotSettled,
    Refused,
    UnknownAxis,
    WireMismatch,
)
from .wire import WIRE_VERSION, layouts

__all__ = [
    "AccessDenied", "AxisStatus", "Busy", "Client", "Failed", "FractuneError", "GatewayClient",
    "Invalid", "NoDaemon", "NotSettled", "Nothing", "NothingStaged", "Refused", "Sample",
    "SharedMemoryClient", "TuneResult", "UnknownAxis", "Watch", "WireMismatch", "WIRE_VERSION",
    "connect", "layouts",
]
