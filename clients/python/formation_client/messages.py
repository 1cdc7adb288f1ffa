"""ctypes mirrors of the fleet's wire types (docs/messages.md, shared/src/msg.rs).

Each class carries the iceoryx2 type name in ``type_name()``: the bindings read it (see
``iceoryx2.get_type_name``) and iceoryx2 refuses to open a service whose type name, size or
alignment differ from the creator's, so a layout drift fails loudly at open time.
"""

from __future__ import annotations

import ctypes

__all__ = [
    "PoseEntry",
    "PoseStateEntry",
    "PosesHeader",
    "CommandMsg",
    "PerturbMsg",
    "StepRecordHeader",
    "StepRobotEntry",
    "PERTURB_BY",
    "PERTURB_TO",
    "FLAG_REPOSITIONED",
    "FLAG_CLAMPED_V",
    "FLAG_CLAMPED_W",
    "FLAG_STOPPED",
    "FLAG_HELD",
    "FLAG_LEFT",
    "FLAG_OUT",
    "STATE_ACTIVE",
    "STATE_HELD",
    "STATE_STOPPED",
    "STATE_LEFT",
]

PERTURB_BY = 0
"""``PerturbMsg.kind``: add (x, y, theta) to the pose."""
PERTURB_TO = 1
"""``PerturbMsg.kind``: replace the pose with (x, y, theta)."""

FLAG_REPOSITIONED = 1
FLAG_CLAMPED_V = 2
FLAG_CLAMPED_W = 4
FLAG_STOPPED = 8
FLAG_HELD = 16
FLAG_LEFT = 32
FLAG_OUT = 64

STATE_ACTIVE = 0
"""``PoseStateEntry.state``: in the formation, its controller answered."""
STATE_HELD = 1
"""``PoseStateEntry.state``: in the formation, keeps its last command after a miss."""
STATE_STOPPED = 2
"""``PoseStateEntry.state``: out of the formation, stopped by the plant."""
STATE_LEFT = 3
"""``PoseStateEntry.state``: out of the formation, parked by an operator or the scenario."""

_u64, _u32, _f64 = ctypes.c_uint64, ctypes.c_uint32, ctypes.c_double


class PoseEntry(ctypes.Structure):
    """One robot's pose [m, m, rad]; inside a poses and a telemetry element."""

    _fields_ = [("x", _f64), ("y", _f64), ("theta", _f64)]

    @staticmethod
    def type_name() -> str:
        """iceoryx2 type name."""
        return "formation::PoseEntryV1"


class PoseStateEntry(ctypes.Structure):
    """One robot's pose and membership state (``STATE_*``); element of the poses slice."""

    _fields_ = [("pose", PoseEntry), ("state", _u32), ("_reserved", _u32)]

    @staticmethod
    def type_name() -> str:
        """iceoryx2 type name."""
        return "formation::PoseEntryV2"


class PosesHeader(ctypes.Structure):
    """User header of a poses sample: step k, scenario hash, t [s], publish stamp [ns],
    membership epoch, n."""

    _fields_ = [
        ("k", _u64),
        ("scenario_hash", _u64),
        ("t", _f64),
        ("t_publish_ns", _u64),
        ("epoch", _u64),
        ("n", _u32),
        ("_reserved", _u32),
    ]

    @staticmethod
    def type_name() -> str:
        """iceoryx2 type name."""
        return "formation::PosesHeaderV2"


class CommandMsg(ctypes.Structure):
    """One agent's command (v [m/s], w [rad/s]) for step k, before the plant's clamp."""

    _fields_ = [
        ("k", _u64),
        ("scenario_hash", _u64),
        ("v", _f64),
        ("w", _f64),
        ("t_wake_ns", _u64),
        ("t_publish_ns", _u64),
        ("agent_id", _u32),
        ("_reserved", _u32),
    ]

    @staticmethod
    def type_name() -> str:
        """iceoryx2 type name."""
        return "formation::CommandMsgV1"


class PerturbMsg(ctypes.Structure):
    """A disturbance request; ``agent_id`` is 0-based, ``kind`` is PERTURB_BY or PERTURB_TO.

    ``request_id`` is the client's: the plant echoes it in its PerturbReply.
    """

    _fields_ = [
        ("scenario_hash", _u64),
        ("request_id", _u64),
        ("x", _f64),
        ("y", _f64),
        ("theta", _f64),
        ("t_publish_ns", _u64),
        ("agent_id", _u32),
        ("kind", _u32),
    ]

    @staticmethod
    def type_name() -> str:
        """iceoryx2 type name."""
        return "formation::PerturbMsgV2"


PERTURB_STATUS = {
    0: "accepted",
    1: "foreign scenario",
    2: "unknown robot",
    3: "unknown kind",
    4: "non-finite value",
    5: "over the bound",
    6: "not supported by this plant",
}
"""PerturbReply.status values and their labels (docs/messages.md)."""

PERTURB_ACCEPTED = 0


class PerturbReply(ctypes.Structure):
    """The plant's answer to one PerturbMsg: accepted at step k, or refused (``status``)."""

    _fields_ = [
        ("request_id", _u64),
        ("scenario_hash", _u64),
        ("k", _u64),
        ("t", _f64),
        ("pose", PoseEntry),
        ("t_publish_ns", _u64),
        ("agent_id", _u32),
        ("status", _u32),
    ]

    @staticmethod
    def type_name() -> str:
        """iceoryx2 type name."""
        return "formation::PerturbReplyV1"


class StepRecordHeader(ctypes.Structure):
    """User header of a telemetry sample: the plant's record of step k."""

    _fields_ = [
        ("k", _u64),
        ("scenario_hash", _u64),
        ("t", _f64),
        ("t_publish_ns", _u64),
        ("loop_latency_ns", _u64),
        ("n", _u32),
        ("misses", _u32),
    ]

    @staticmethod
    def type_name() -> str:
        """iceoryx2 type name."""
        return "formation::StepRecordHeaderV1"


class StepRobotEntry(ctypes.Structure):
    """One robot in step k: pose, applied v/w, command latency [ns], missed, flags."""

    _fields_ = [
        ("pose", PoseEntry),
        ("v", _f64),
        ("w", _f64),
        ("cmd_latency_ns", _u64),
        ("missed", _u32),
        ("flags", _u32),
    ]

    @staticmethod
    def type_name() -> str:
        """iceoryx2 type name."""
        return "formation::StepRobotEntryV1"
