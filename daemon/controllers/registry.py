"""The controllers by name: what `cmd/controller` switches to and `standup ctl controller` offers.

One table, name -> builder. A builder takes the decoded `controller` payload (its fields
as daemon/remote/REMOTE.md lists them: angles in deg) and returns the controller, in SI units.
The learned controller is the one entry without a builder: it is the loaded learner itself
(cmd/load), not built from a payload. Adding a controller is a class in `base` (or a module of
its own), a row here and its payload type in daemon/remote/commands.py (the schema the clients
read; tests/remote/test_command_schema.py checks that the two name the same controllers).
"""

from __future__ import annotations

import math
from typing import Any, Callable

from standup.daemon.controllers.base import Controller, Damping, PDHold, PostureSequence, ZeroTorque


def radians(pairs: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """(hip, knee) pairs in deg -> rad."""
    return [(math.radians(hip), math.radians(knee)) for hip, knee in pairs]


#: name -> builder; "learned" (controllers.learned.LearnedController, the loaded learner) has none.
REGISTRY: dict[str, Callable[[Any], Controller] | None] = {
    ZeroTorque.name: lambda p: ZeroTorque(),
    Damping.name: lambda p: Damping(p.b),
    PDHold.name: lambda p: PDHold(math.radians(p.hip_deg), math.radians(p.knee_deg)),
    PostureSequence.name: lambda p: PostureSequence(radians(p.sequence_deg), reach=math.radians(p.reach_deg),
                                                    time_limit=p.time_limit),
    "learned": None,
}
NAMES = tuple(REGISTRY)


def build(name: str, payload: Any) -> Controller:
    """The controller `name` from its payload; ValueError for an unknown name or the learned one."""
    builder = REGISTRY.get(name)
    if builder is None:
        raise ValueError(f"controller {name!r}: not one built from a payload")
    return builder(payload)
