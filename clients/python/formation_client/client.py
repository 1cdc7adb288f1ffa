"""Open a running fleet's services with the official iceoryx2 bindings (0.10.0).

Facts of the 0.10.0 bindings this module relies on (checked against the installed package):

- ``iceoryx2.config.default()`` gives the built-in defaults (no config file is read, like the
  Rust side's ``Config::default()``); ``cfg.global_cfg`` is a live view, so
  ``cfg.global_cfg.prefix = FileName.new(prefix)`` sets the prefix.
- ``service_builder(name).publish_subscribe(iox2.Slice[PoseStateEntry]).user_header(PosesHeader)``
  opens a slice service with a user header; the type names come from each ctypes class's
  ``type_name()``.
- ``Sample.payload()`` of a slice service returns a ``Slice`` whose ``len()`` is the payload
  size in *bytes*, not elements (96 for 4 poses): indexing past ``n`` reads foreign memory.
  ``Sample.header.number_of_elements`` is right, so this module reads the elements with it.
- ``open()`` without explicit limits verifies none, so the client works for any fleet size.
"""

from __future__ import annotations

import ctypes
import math
import os
import time
from dataclasses import dataclass, field
from typing import Optional

import iceoryx2 as iox2

from .messages import (
    PERTURB_BY,
    PERTURB_STATUS,
    PERTURB_TO,
    PerturbMsg,
    PerturbReply,
    PoseEntry,
    PoseStateEntry,
    PosesHeader,
    StepRecordHeader,
    StepRobotEntry,
)

DEFAULT_PREFIX = "formation_"
"""The prefix the fleet uses when neither ``--prefix`` nor ``FORMATION_PREFIX`` is set."""

# The plant refuses larger moves (see docs/messages.md); checking here gives a clear error
# before the request is sent (the plant's reply would say "over the bound").
MAX_PERTURB_M = 1.0
MAX_PERTURB_RAD = math.pi

Pose = tuple[float, float, float]


class FleetError(RuntimeError):
    """The fleet's services cannot be opened or used."""


@dataclass(frozen=True)
class Poses:
    """One poses sample, copied out of shared memory."""

    k: int
    t: float
    scenario_hash: int
    t_publish_ns: int
    poses: list[Pose]
    epoch: int = 0
    """Membership epoch: +1 whenever the set of robots in the formation changes."""
    states: list[int] = field(default_factory=list)
    """Each robot's membership state (``STATE_*`` of messages.py)."""


@dataclass(frozen=True)
class Reply:
    """The plant's answer to one perturb request."""

    request_id: int
    k: int
    t: float
    agent_id: int
    status: int
    pose: Pose

    @property
    def accepted(self) -> bool:
        """Whether the plant applied the request (at the start of step ``k``)."""
        return self.status == 0

    @property
    def reason(self) -> str:
        """``accepted`` or why the plant refused it."""
        return PERTURB_STATUS.get(self.status, f"status {self.status}")


@dataclass(frozen=True)
class Telemetry:
    """One telemetry sample: the plant's record of step k, copied out of shared memory."""

    k: int
    t: float
    scenario_hash: int
    loop_latency_ns: int
    misses: int
    poses: list[Pose]
    commands: list[tuple[float, float]]
    flags: list[int]


def _monotonic_ns() -> int:
    # The fleet stamps with CLOCK_MONOTONIC; time.monotonic_ns is the same clock on Linux.
    return time.monotonic_ns()


def _elements(sample: iox2.Sample, t: type[ctypes.Structure]) -> ctypes.Array:
    """The slice elements of ``sample`` (see the module docstring for why not ``payload()``)."""
    n = sample.header.number_of_elements
    return (t * n).from_address(sample.payload_ptr)


class Fleet:
    """A client of one fleet (or one ``formation-monitor replay``): poses, telemetry, perturb.

    Opens the poses subscriber at once; the telemetry subscriber and the perturb publisher only
    when first used, so a client takes no more of the fleet's port slots than it needs.
    """

    def __init__(
        self,
        run: str,
        prefix: Optional[str] = None,
        node_name: str = "pyclient",
        poses_buffer: int = 16,
        telemetry_buffer: int = 4096,
    ) -> None:
        """Open fleet ``run`` under ``prefix`` (default: ``FORMATION_PREFIX`` or formation_)."""
        self.run = run
        self.prefix = prefix or os.environ.get("FORMATION_PREFIX") or DEFAULT_PREFIX
        self._telemetry_buffer = telemetry_buffer
        self.scenario_hash: Optional[int] = None
        self.n: Optional[int] = None
        cfg = iox2.config.default()
        cfg.global_cfg.prefix = iox2.FileName.new(self.prefix)
        try:
            # Disabled: Ctrl-C stays Python's KeyboardInterrupt instead of iceoryx2's flag.
            self._node = (
                iox2.NodeBuilder.new()
                .name(iox2.NodeName.new(node_name))
                .config(cfg)
                .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
                .create(iox2.ServiceType.Ipc)
            )
            self._poses_sub = (
                self._pubsub("poses", iox2.Slice[PoseStateEntry], PosesHeader)
                .subscriber_builder()
                .buffer_size(poses_buffer)
                .create()
            )
            self._poses_listener = self._event("poses").listener_builder().create()
        except Exception as e:  # the bindings raise one exception class per failing call
            raise FleetError(f"cannot open fleet {run!r} (prefix {self.prefix!r}): {e!r}") from e
        self._telem_sub: Optional[iox2.Subscriber] = None
        self._telem_listener: Optional[iox2.Listener] = None
        self._perturb_pub: Optional[iox2.Publisher] = None
        self._perturb_notifier: Optional[iox2.Notifier] = None
        self._reply_sub: Optional[iox2.Subscriber] = None
        self._reply_listener: Optional[iox2.Listener] = None
        self._replies: dict[int, Reply] = {}
        self._next_request = 1

    def _name(self, channel: str) -> iox2.ServiceName:
        return iox2.ServiceName.new(f"formation/{self.run}/{channel}")

    def _pubsub(self, channel: str, payload: type, header: Optional[type] = None):
        b = self._node.service_builder(self._name(channel)).publish_subscribe(payload)
        if header is not None:
            b = b.user_header(header)
        return b.open()

    def _event(self, channel: str):
        return self._node.service_builder(self._name(f"{channel}.event")).event().open()

    def _learn(self, scenario_hash: int, n: int) -> None:
        self.scenario_hash, self.n = scenario_hash, n

    def receive_poses(self) -> list[Poses]:
        """Every poses sample buffered now, oldest first (at most ``poses_buffer``)."""
        out = []
        while (s := self._poses_sub.receive()) is not None:
            h = s.user_header().contents
            entries = _elements(s, PoseStateEntry)
            poses = [(e.pose.x, e.pose.y, e.pose.theta) for e in entries]
            states = [e.state for e in entries]
            out.append(Poses(h.k, h.t, h.scenario_hash, h.t_publish_ns, poses, h.epoch, states))
            self._learn(h.scenario_hash, h.n)
            del s  # releases the sample back to the plant now, not at garbage collection
        return out

    def wait_poses(self, timeout: float) -> list[Poses]:
        """Sleep until poses arrive or ``timeout`` seconds pass; returns what is buffered."""
        got = self.receive_poses()
        if got:
            return got
        # 50 ms slices: the first sample after connecting may arrive without its own wake-up.
        end = time.monotonic() + timeout
        while not got and (left := end - time.monotonic()) > 0:
            self._poses_listener.timed_wait(iox2.Duration.from_secs_f64(min(left, 0.05)))
            got = self.receive_poses()
        return got

    def _open_telemetry(self) -> None:
        if self._telem_sub is None:
            service = self._pubsub("telemetry", iox2.Slice[StepRobotEntry], StepRecordHeader)
            self._telem_sub = (
                service.subscriber_builder().buffer_size(self._telemetry_buffer).create()
            )
            self._telem_listener = self._event("telemetry").listener_builder().create()

    def receive_telemetry(self) -> list[Telemetry]:
        """Every telemetry sample buffered now, oldest first; subscribes on first call."""
        self._open_telemetry()
        assert self._telem_sub is not None
        out = []
        while (s := self._telem_sub.receive()) is not None:
            h = s.user_header().contents
            robots = list(_elements(s, StepRobotEntry))
            out.append(
                Telemetry(
                    k=h.k,
                    t=h.t,
                    scenario_hash=h.scenario_hash,
                    loop_latency_ns=h.loop_latency_ns,
                    misses=h.misses,
                    poses=[(r.pose.x, r.pose.y, r.pose.theta) for r in robots],
                    commands=[(r.v, r.w) for r in robots],
                    flags=[r.flags for r in robots],
                )
            )
            self._learn(h.scenario_hash, h.n)
            del robots, s
        return out

    def wait_telemetry(self, timeout: float) -> list[Telemetry]:
        """Sleep until telemetry arrives or ``timeout`` seconds pass; returns what is buffered."""
        got = self.receive_telemetry()
        end = time.monotonic() + timeout
        while not got and (left := end - time.monotonic()) > 0:
            assert self._telem_listener is not None
            self._telem_listener.timed_wait(iox2.Duration.from_secs_f64(min(left, 0.05)))
            got = self.receive_telemetry()
        return got

    def perturb(self, agent_id: int, x: float, y: float, theta: float, kind: int) -> int:
        """Ask the plant to move robot ``agent_id`` (0-based) at its next step.

        Needs the scenario hash and n, learnt from a poses or telemetry sample first. Returns
        the request id; the plant's answer comes with :meth:`wait_reply`.
        """
        if self.scenario_hash is None or self.n is None:
            raise FleetError("no sample received yet: the scenario hash is unknown")
        if not 0 <= agent_id < self.n:
            raise ValueError(f"agent_id {agent_id} not in 0..{self.n} (0-based)")
        if not all(math.isfinite(v) for v in (x, y, theta)):
            raise ValueError("x, y and theta must be finite")
        if kind == PERTURB_BY and (math.hypot(x, y) > MAX_PERTURB_M or abs(theta) > MAX_PERTURB_RAD):
            raise ValueError(f"the plant refuses moves beyond {MAX_PERTURB_M} m / pi rad")
        return self.send_perturb(PerturbMsg(self.scenario_hash, 0, x, y, theta, 0, agent_id, kind))

    def send_perturb(self, msg: PerturbMsg) -> int:
        """Send ``msg`` as it is, but for a fresh ``request_id`` and the time; return the id.

        No checks: the plant's reply says what it made of the request.
        """
        if self._perturb_pub is None:
            # The reply subscriber exists before the first request, so no reply is missed.
            self._reply_sub = self._pubsub("perturb_reply", PerturbReply).subscriber_builder().create()
            self._reply_listener = self._event("perturb_reply").listener_builder().create()
            self._perturb_pub = self._pubsub("perturb", PerturbMsg).publisher_builder().create()
            self._perturb_notifier = self._event("perturb").notifier_builder().create()
        msg.request_id = (os.getpid() << 32) | self._next_request
        self._next_request += 1
        msg.t_publish_ns = _monotonic_ns()
        self._perturb_pub.send_copy(msg)
        assert self._perturb_notifier is not None
        self._perturb_notifier.notify()
        return msg.request_id

    def receive_replies(self) -> dict[int, Reply]:
        """Every reply to this client's requests received so far, by request id."""
        while self._reply_sub is not None and (s := self._reply_sub.receive()) is not None:
            r = s.payload().contents
            self._replies[r.request_id] = Reply(
                r.request_id, r.k, r.t, r.agent_id, r.status, (r.pose.x, r.pose.y, r.pose.theta)
            )
            del s
        return self._replies

    def wait_reply(self, request_id: int, timeout: float) -> Optional[Reply]:
        """The plant's reply to ``request_id``, waiting up to ``timeout`` s; None if none came."""
        end = time.monotonic() + timeout
        while True:
            reply = self.receive_replies().get(request_id)
            left = end - time.monotonic()
            if reply is not None or left <= 0 or self._reply_listener is None:
                return reply
            # Bounded: a wake-up can be lost; the samples are the truth.
            self._reply_listener.timed_wait(iox2.Duration.from_secs_f64(min(left, 0.05)))

    def perturb_by(self, agent_id: int, dx: float, dy: float, dtheta: float = 0.0) -> int:
        """Move robot ``agent_id`` (0-based) by (dx [m], dy [m], dtheta [rad])."""
        return self.perturb(agent_id, dx, dy, dtheta, PERTURB_BY)

    def perturb_to(self, agent_id: int, x: float, y: float, theta: float) -> int:
        """Move robot ``agent_id`` (0-based) to (x [m], y [m], theta [rad])."""
        return self.perturb(agent_id, x, y, theta, PERTURB_TO)

    def close(self) -> None:
        """Release the ports and the node (ports first: they belong to the node)."""
        for port in ("_perturb_notifier", "_perturb_pub", "_reply_listener", "_reply_sub",
                     "_telem_listener", "_telem_sub", "_poses_listener", "_poses_sub"):
            p = getattr(self, port, None)
            if p is not None:
                p.delete()
                setattr(self, port, None)
        self._node = None

    def __enter__(self) -> "Fleet":
        """Context manager: ``with Fleet(run) as fleet: ...``."""
        return self

    def __exit__(self, *exc: object) -> None:
        """Close on leaving the ``with`` block."""
        self.close()


def load_references(run_csv: str) -> list[list[Pose]]:
    """Reference poses per step from any run.csv of the scenario (columns x_r_i, y_r_i, theta_r_i).

    References are not on the wire; they depend only on the scenario and k, so the run.csv of
    ``formation-plant --scenario FILE --in-process --out DIR`` (under a second) provides them.
    """
    with open(run_csv, encoding="utf-8") as f:
        header = f.readline().strip().split(",")
        n = sum(1 for c in header if c.startswith("x_r_"))
        cols = [[header.index(f"{c}_{i}") for c in ("x_r", "y_r", "theta_r")] for i in range(1, n + 1)]
        refs = []
        for line in f:
            v = line.strip().split(",")
            refs.append([(float(v[a]), float(v[b]), float(v[c])) for a, b, c in cols])
    return refs


def tracking_errors(poses: list[Pose], refs: list[Pose]) -> list[float]:
    """|e_i| = |p_r,i - p_i| per robot [m] (11a,b)."""
    return [math.hypot(r[0] - p[0], r[1] - p[1]) for p, r in zip(poses, refs)]


def formation_errors(poses: list[Pose], refs: list[Pose]) -> dict[tuple[int, int], float]:
    """delta_ij = |p_r,i - p_r,j| - |p_i - p_j| for i < j, 1-based keys [m] (47)."""
    out = {}
    for i in range(len(poses)):
        for j in range(i + 1, len(poses)):
            dr = math.hypot(refs[i][0] - refs[j][0], refs[i][1] - refs[j][1])
            d = math.hypot(poses[i][0] - poses[j][0], poses[i][1] - poses[j][1])
            out[(i + 1, j + 1)] = dr - d
    return out
