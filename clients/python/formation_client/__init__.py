"""Python client of a running formation fleet (or a ``formation-monitor replay``).

>>> from formation_client import Fleet
>>> with Fleet(run="paper-ellipse-...") as fleet:
...     step = fleet.next_poses(timeout=1.0)

See docs/messages.md for the wire contract the ctypes structures in ``messages`` mirror.
"""

from .client import Fleet, FleetError, Poses, Reply, Telemetry, formation_errors, tracking_errors
from .messages import (
    PERTURB_BY,
    PERTURB_TO,
    CommandMsg,
    PerturbMsg,
    PerturbReply,
    PoseEntry,
    PoseStateEntry,
    PosesHeader,
    StepRecordHeader,
    StepRobotEntry,
)

__all__ = [
    "Fleet",
    "FleetError",
    "Poses",
    "Telemetry",
    "formation_errors",
    "tracking_errors",
    "PERTURB_BY",
    "PERTURB_TO",
    "CommandMsg",
    "PerturbMsg",
    "PerturbReply",
    "Reply",
    "PoseEntry",
    "PoseStateEntry",
    "PosesHeader",
    "StepRecordHeader",
    "StepRobotEntry",
]
