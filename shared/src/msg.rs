//! Wire payloads of the fleet: what the plant, the agents and the monitor exchange over
//! iceoryx2 shared memory.
//!
//! Every type here is `#[repr(C)]`, holds no pointers and has no implicit padding: fields are
//! ordered by size (8-byte fields first, then 4-byte ones, padded to 8 with an explicit
//! `_reserved` word), so a process built from another commit, or another language, reads the
//! same bytes. The `#[type_name(...)]` strings are the contract iceoryx2 checks when a process
//! opens a service; bump the `V<n>` suffix whenever a layout changes, so that old and new
//! processes refuse to talk instead of misreading each other.
//!
//! Units: positions in metres, angles in radians, speeds in m/s and rad/s, simulation time in
//! seconds, timestamps in nanoseconds of `CLOCK_MONOTONIC` (see [`monotonic_ns`]); that clock
//! is shared by all processes of one machine, so stamps from different processes subtract.
//!
//! The derive of `ZeroCopySend` expands to an `unsafe impl` (the `unsafe_code` lint does not
//! fire on the macro's output, so no `allow` is needed). Its safety contract (`repr(C)`,
//! self-contained, no pointers) is what the layout test at the bottom pins down.

use iceoryx2::prelude::ZeroCopySend;

/// Current `CLOCK_MONOTONIC` reading in nanoseconds.
///
/// `std::time::Instant` uses the same clock on Linux but does not expose its raw value, and the
/// raw value is what makes stamps comparable across processes.
pub fn monotonic_ns() -> u64 {
    clock_ns(libc::CLOCK_MONOTONIC)
}

/// `t` as a [`monotonic_ns`] reading (both are CLOCK_MONOTONIC on Linux): for comparing an
/// [`std::time::Instant`] with the timestamps in the messages.
pub fn monotonic_ns_at(t: std::time::Instant) -> u64 {
    let (now, now_ns) = (std::time::Instant::now(), monotonic_ns());
    match now.checked_duration_since(t) {
        Some(ago) => now_ns.saturating_sub(ago.as_nanos() as u64),
        None => now_ns.saturating_add((t - now).as_nanos() as u64),
    }
}

/// Reading of clock `clock` in nanoseconds; `clock` must be one every Linux has
/// (CLOCK_MONOTONIC, CLOCK_PROCESS_CPUTIME_ID).
#[inline]
pub(crate) fn clock_ns(clock: libc::clockid_t) -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, exclusively borrowed timespec; the callers' clocks always exist
    // on Linux, so the call cannot fail with a valid pointer.
    #[allow(unsafe_code)]
    let rc = unsafe { libc::clock_gettime(clock, &mut ts) };
    debug_assert_eq!(rc, 0, "clock_gettime({clock}) failed");
    (ts.tv_sec as u64)
        .saturating_mul(1_000_000_000)
        .saturating_add(ts.tv_nsec as u64)
}

/// Pose of one robot: one element of the poses slice.
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("formation::PoseEntryV1")]
#[repr(C)]
pub struct PoseEntry {
    /// Position x [m].
    pub x: f64,
    /// Position y [m].
    pub y: f64,
    /// Heading θ [rad].
    pub theta: f64,
}

/// One robot in the poses sample: its pose and its membership state.
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("formation::PoseEntryV2")]
#[repr(C)]
pub struct PoseStateEntry {
    /// Pose [m, m, rad].
    pub pose: PoseEntry,
    /// [`crate::membership::State`] as `u32`: 0 active, 1 held, 2 stopped, 3 left (an enum
    /// field would make every foreign bit pattern UB).
    pub state: u32,
    /// Zero; explicit padding.
    pub _reserved: u32,
}

impl PoseStateEntry {
    /// An entry for a robot at `(x, y, θ)` in `state`.
    pub fn new(x: f64, y: f64, theta: f64, state: crate::membership::State) -> Self {
        Self {
            pose: PoseEntry { x, y, theta },
            state: state as u32,
            _reserved: 0,
        }
    }

    /// The decoded state, or the raw value when it is none of the known ones.
    // Inlined across crates: an agent decodes every robot's state every step.
    #[inline]
    pub fn state(&self) -> Result<crate::membership::State, u32> {
        crate::membership::State::from_wire(self.state).ok_or(self.state)
    }
}

/// User header of the poses sample; the payload is a slice of `n` [`PoseStateEntry`], index =
/// agent id.
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("formation::PosesHeaderV2")]
#[repr(C)]
pub struct PosesHeader {
    /// Step index.
    pub k: u64,
    /// Hash of the scenario the plant runs; receivers drop samples of any other scenario.
    pub scenario_hash: u64,
    /// Simulation time of step k [s].
    pub t: f64,
    /// When the plant published the sample [ns, CLOCK_MONOTONIC].
    pub t_publish_ns: u64,
    /// Membership epoch: grows by one whenever the set of robots in the formation changes, so
    /// that two samples with one epoch name the same set.
    pub epoch: u64,
    /// Number of robots, equal to the slice length.
    pub n: u32,
    /// Zero; keeps the size a multiple of 8 without implicit padding.
    pub _reserved: u32,
}

/// Command of one agent for step k.
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("formation::CommandMsgV1")]
#[repr(C)]
pub struct CommandMsg {
    /// Step index of the poses the command was computed from.
    pub k: u64,
    /// Scenario hash of the sender.
    pub scenario_hash: u64,
    /// Linear speed command [m/s], before the plant's clamp.
    pub v: f64,
    /// Angular speed command [rad/s], before the plant's clamp.
    pub w: f64,
    /// When the agent woke up with the poses of step k [ns, CLOCK_MONOTONIC].
    pub t_wake_ns: u64,
    /// When the agent published this command [ns, CLOCK_MONOTONIC].
    pub t_publish_ns: u64,
    /// Sender's agent id, `0..n`.
    pub agent_id: u32,
    /// Zero; explicit padding.
    pub _reserved: u32,
}

/// How a [`PerturbMsg`] moves the robot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum PerturbKind {
    /// Add `(x, y, theta)` to the current pose.
    By = 0,
    /// Replace the pose with `(x, y, theta)`.
    To = 1,
    /// Park the robot: it leaves the formation (x, y, theta are ignored, send 0).
    Leave = 2,
    /// Take a parked robot back into the formation (x, y, theta are ignored, send 0).
    Join = 3,
}

impl TryFrom<u32> for PerturbKind {
    type Error = u32;

    fn try_from(value: u32) -> Result<Self, u32> {
        match value {
            0 => Ok(Self::By),
            1 => Ok(Self::To),
            2 => Ok(Self::Leave),
            3 => Ok(Self::Join),
            other => Err(other),
        }
    }
}

/// A disturbance request from the monitor, applied by the plant at the start of its next step.
///
/// V2 added `request_id`: the plant answers every request with a [`PerturbReply`] carrying
/// it, so a client can match the answer to its request.
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("formation::PerturbMsgV2")]
#[repr(C)]
pub struct PerturbMsg {
    /// Scenario hash of the sender.
    pub scenario_hash: u64,
    /// Chosen by the client; echoed in the plant's [`PerturbReply`].
    pub request_id: u64,
    /// `dx` for [`PerturbKind::By`], `x` for [`PerturbKind::To`] [m].
    pub x: f64,
    /// `dy` for [`PerturbKind::By`], `y` for [`PerturbKind::To`] [m].
    pub y: f64,
    /// `dθ` for [`PerturbKind::By`], `θ` for [`PerturbKind::To`] [rad].
    pub theta: f64,
    /// When the request was published [ns, CLOCK_MONOTONIC].
    pub t_publish_ns: u64,
    /// Target robot, `0..n`.
    pub agent_id: u32,
    /// [`PerturbKind`] as `u32` (an enum field would make every foreign bit pattern UB):
    /// 0 by, 1 to, 2 leave, 3 join.
    pub kind: u32,
}

impl PerturbMsg {
    /// A relative disturbance: pose += (dx, dy, dθ).
    pub fn by(agent_id: u32, dx: f64, dy: f64, dtheta: f64) -> Self {
        Self::new(agent_id, PerturbKind::By, dx, dy, dtheta)
    }

    /// An absolute disturbance: pose = (x, y, θ).
    pub fn to(agent_id: u32, x: f64, y: f64, theta: f64) -> Self {
        Self::new(agent_id, PerturbKind::To, x, y, theta)
    }

    /// A request that robot `agent_id` leave the formation (an operator parking it).
    pub fn leave(agent_id: u32) -> Self {
        Self::new(agent_id, PerturbKind::Leave, 0.0, 0.0, 0.0)
    }

    /// A request that parked robot `agent_id` join the formation again.
    pub fn join(agent_id: u32) -> Self {
        Self::new(agent_id, PerturbKind::Join, 0.0, 0.0, 0.0)
    }

    fn new(agent_id: u32, kind: PerturbKind, x: f64, y: f64, theta: f64) -> Self {
        Self {
            scenario_hash: 0,
            request_id: 0,
            x,
            y,
            theta,
            t_publish_ns: 0,
            agent_id,
            kind: kind as u32,
        }
    }

    /// The decoded kind, or the raw value when it is none of the known ones.
    pub fn kind(&self) -> Result<PerturbKind, u32> {
        PerturbKind::try_from(self.kind)
    }
}

/// The plant's answer to one [`PerturbMsg`], published on `perturb_reply`.
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("formation::PerturbReplyV1")]
#[repr(C)]
pub struct PerturbReply {
    /// The request's `request_id`.
    pub request_id: u64,
    /// Scenario hash of the plant (a refused foreign request learns the fleet's).
    pub scenario_hash: u64,
    /// Step at whose start the robot was repositioned, or during which the request was refused.
    pub k: u64,
    /// Simulated time of step `k` [s].
    pub t: f64,
    /// Accepted: the robot's pose after the move; refused: its unchanged pose (0 for an
    /// unknown robot) [m, m, rad].
    pub pose: PoseEntry,
    /// When the plant published this reply [ns, CLOCK_MONOTONIC].
    pub t_publish_ns: u64,
    /// The request's target robot, as received (0-based).
    pub agent_id: u32,
    /// [`PerturbStatus`] as `u32`.
    pub status: u32,
}

/// Why a perturb request was accepted or refused ([`PerturbReply::status`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum PerturbStatus {
    /// Applied at the start of step `k`.
    Accepted = 0,
    /// The request's scenario hash is not the fleet's.
    ForeignScenario = 1,
    /// `agent_id` is not below the fleet's n.
    UnknownAgent = 2,
    /// `kind` is neither by (0) nor to (1).
    UnknownKind = 3,
    /// A value is NaN or infinite.
    NonFinite = 4,
    /// The move is larger than the plant's bound (1 m, π rad by default).
    OverTheBound = 5,
    /// This plant repositions nothing (real robots behind `formation-ros2 robots`).
    NotSupported = 6,
}

impl PerturbStatus {
    /// Every status, in wire order.
    pub const ALL: [PerturbStatus; 7] = [
        Self::Accepted,
        Self::ForeignScenario,
        Self::UnknownAgent,
        Self::UnknownKind,
        Self::NonFinite,
        Self::OverTheBound,
        Self::NotSupported,
    ];

    /// The status of a wire value, or the value when it is none of the known ones.
    pub fn from_wire(value: u32) -> Result<Self, u32> {
        Self::ALL
            .into_iter()
            .find(|s| *s as u32 == value)
            .ok_or(value)
    }

    /// How a person reads it: `accepted`, `over the bound`, ...
    pub fn label(self) -> &'static str {
        match self {
            Self::Accepted => "accepted",
            Self::ForeignScenario => "foreign scenario",
            Self::UnknownAgent => "unknown robot",
            Self::UnknownKind => "unknown kind",
            Self::NonFinite => "non-finite value",
            Self::OverTheBound => "over the bound",
            Self::NotSupported => "not supported by this plant",
        }
    }
}

/// User header of the per-step telemetry sample; the payload is a slice of `n`
/// [`StepRobotEntry`], index = agent id.
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("formation::StepRecordHeaderV1")]
#[repr(C)]
pub struct StepRecordHeader {
    /// Step index.
    pub k: u64,
    /// Scenario hash of the plant.
    pub scenario_hash: u64,
    /// Simulation time of step k [s].
    pub t: f64,
    /// When the plant published this record [ns, CLOCK_MONOTONIC].
    pub t_publish_ns: u64,
    /// Plant loop latency of step k: poses published → commands collected [ns].
    pub loop_latency_ns: u64,
    /// Number of robots, equal to the slice length.
    pub n: u32,
    /// How many robots missed the deadline in step k.
    pub misses: u32,
}

/// The plant's view of one robot in step k.
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("formation::StepRobotEntryV1")]
#[repr(C)]
pub struct StepRobotEntry {
    /// Pose after disturbances, the one the agents saw [m, m, rad].
    pub pose: PoseEntry,
    /// Applied (clamped) linear speed [m/s].
    pub v: f64,
    /// Applied (clamped) angular speed [rad/s].
    pub w: f64,
    /// Poses published → this robot's command received [ns]; 0 when missed.
    pub cmd_latency_ns: u64,
    /// 1 when no command of step k arrived before the deadline, else 0.
    pub missed: u32,
    /// Bit set of what the plant did to this robot in step k: [`FLAG_REPOSITIONED`],
    /// [`FLAG_CLAMPED_V`], [`FLAG_CLAMPED_W`], [`FLAG_STOPPED`].
    pub flags: u32,
}

/// A recorder's acknowledgement to the plant: every step before `k_next` has reached it.
///
/// In lockstep the plant runs no more than [`crate::ipc::RECORDER_WINDOW`] steps ahead of
/// the slowest recorder that publishes these, so a recorder starved of CPU slows the run
/// instead of losing its oldest records to the telemetry buffer's overflow.
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("formation::ProgressMsgV1")]
#[repr(C)]
pub struct ProgressMsg {
    /// The next step the recorder waits for: it holds every step `0..k_next`.
    pub k_next: u64,
    /// Scenario hash of the recorder.
    pub scenario_hash: u64,
    /// When the recorder published this acknowledgement [ns, CLOCK_MONOTONIC].
    pub t_publish_ns: u64,
}

/// The robot was repositioned (scheduled disturbance or `perturb`) at t_k.
pub const FLAG_REPOSITIONED: u32 = 1;
/// The actuator clamp changed v.
pub const FLAG_CLAMPED_V: u32 = 2;
/// The actuator clamp changed ω.
pub const FLAG_CLAMPED_W: u32 = 4;
/// The robot is stopped (v = ω = 0) after too many consecutive deadline misses.
pub const FLAG_STOPPED: u32 = 8;
/// The robot was held in this step's poses: its controller missed the previous deadline and
/// the robot kept its last command (zero-order hold), still in the formation.
pub const FLAG_HELD: u32 = 16;
/// The robot was parked (`leave`): out of the formation, v = ω = 0.
pub const FLAG_LEFT: u32 = 32;
/// The robot was out of the formation in this step's poses (stopped or left): no agent
/// summed it in (25), (26).
pub const FLAG_OUT: u32 = 64;

#[cfg(test)]
mod tests {
    use super::*;
    use core::mem::{align_of, offset_of, size_of};

    #[test]
    fn layouts_are_padding_free_and_stable() {
        assert_eq!((size_of::<PoseEntry>(), align_of::<PoseEntry>()), (24, 8));
        assert_eq!(offset_of!(PoseEntry, theta), 16);

        assert_eq!(
            (size_of::<PoseStateEntry>(), align_of::<PoseStateEntry>()),
            (32, 8)
        );
        assert_eq!(offset_of!(PoseStateEntry, state), 24);
        assert_eq!(offset_of!(PoseStateEntry, _reserved), 28);

        assert_eq!(
            (size_of::<PosesHeader>(), align_of::<PosesHeader>()),
            (48, 8)
        );
        assert_eq!(offset_of!(PosesHeader, scenario_hash), 8);
        assert_eq!(offset_of!(PosesHeader, t), 16);
        assert_eq!(offset_of!(PosesHeader, t_publish_ns), 24);
        assert_eq!(offset_of!(PosesHeader, epoch), 32);
        assert_eq!(offset_of!(PosesHeader, n), 40);
        assert_eq!(offset_of!(PosesHeader, _reserved), 44);

        assert_eq!((size_of::<CommandMsg>(), align_of::<CommandMsg>()), (56, 8));
        assert_eq!(offset_of!(CommandMsg, v), 16);
        assert_eq!(offset_of!(CommandMsg, w), 24);
        assert_eq!(offset_of!(CommandMsg, t_wake_ns), 32);
        assert_eq!(offset_of!(CommandMsg, t_publish_ns), 40);
        assert_eq!(offset_of!(CommandMsg, agent_id), 48);
        assert_eq!(offset_of!(CommandMsg, _reserved), 52);

        assert_eq!((size_of::<PerturbMsg>(), align_of::<PerturbMsg>()), (56, 8));
        assert_eq!(offset_of!(PerturbMsg, request_id), 8);
        assert_eq!(offset_of!(PerturbMsg, x), 16);
        assert_eq!(offset_of!(PerturbMsg, t_publish_ns), 40);
        assert_eq!(offset_of!(PerturbMsg, agent_id), 48);
        assert_eq!(offset_of!(PerturbMsg, kind), 52);

        assert_eq!(
            (size_of::<PerturbReply>(), align_of::<PerturbReply>()),
            (72, 8)
        );
        assert_eq!(offset_of!(PerturbReply, k), 16);
        assert_eq!(offset_of!(PerturbReply, pose), 32);
        assert_eq!(offset_of!(PerturbReply, t_publish_ns), 56);
        assert_eq!(offset_of!(PerturbReply, agent_id), 64);
        assert_eq!(offset_of!(PerturbReply, status), 68);

        assert_eq!(
            (
                size_of::<StepRecordHeader>(),
                align_of::<StepRecordHeader>()
            ),
            (48, 8)
        );
        assert_eq!(offset_of!(StepRecordHeader, loop_latency_ns), 32);
        assert_eq!(offset_of!(StepRecordHeader, n), 40);
        assert_eq!(offset_of!(StepRecordHeader, misses), 44);

        assert_eq!(
            (size_of::<StepRobotEntry>(), align_of::<StepRobotEntry>()),
            (56, 8)
        );
        assert_eq!(offset_of!(StepRobotEntry, v), 24);
        assert_eq!(offset_of!(StepRobotEntry, w), 32);
        assert_eq!(offset_of!(StepRobotEntry, cmd_latency_ns), 40);
        assert_eq!(offset_of!(StepRobotEntry, missed), 48);
        assert_eq!(offset_of!(StepRobotEntry, flags), 52);

        assert_eq!(
            (size_of::<ProgressMsg>(), align_of::<ProgressMsg>()),
            (24, 8)
        );
        assert_eq!(offset_of!(ProgressMsg, scenario_hash), 8);
        assert_eq!(offset_of!(ProgressMsg, t_publish_ns), 16);
    }

    #[test]
    #[allow(unsafe_code)] // `type_name` is an unsafe trait fn; it only returns a &'static str.
    fn type_names_are_explicit() {
        // SAFETY: reading the name has no preconditions; the unsafety is the implementor's.
        let names = unsafe {
            [
                <PoseEntry as ZeroCopySend>::type_name(),
                <PoseStateEntry as ZeroCopySend>::type_name(),
                <PosesHeader as ZeroCopySend>::type_name(),
                <CommandMsg as ZeroCopySend>::type_name(),
                <PerturbMsg as ZeroCopySend>::type_name(),
                <PerturbReply as ZeroCopySend>::type_name(),
                <StepRecordHeader as ZeroCopySend>::type_name(),
                <StepRobotEntry as ZeroCopySend>::type_name(),
                <ProgressMsg as ZeroCopySend>::type_name(),
            ]
        };
        assert_eq!(
            names,
            [
                "formation::PoseEntryV1",
                "formation::PoseEntryV2",
                "formation::PosesHeaderV2",
                "formation::CommandMsgV1",
                "formation::PerturbMsgV2",
                "formation::PerturbReplyV1",
                "formation::StepRecordHeaderV1",
                "formation::StepRobotEntryV1",
                "formation::ProgressMsgV1",
            ]
        );
    }

    #[test]
    fn perturb_kind_round_trips_and_rejects_unknown() {
        assert_eq!(PerturbMsg::by(3, 1.0, 2.0, 0.5).kind(), Ok(PerturbKind::By));
        assert_eq!(PerturbMsg::to(3, 1.0, 2.0, 0.5).kind(), Ok(PerturbKind::To));
        assert_eq!(PerturbMsg::leave(1).kind(), Ok(PerturbKind::Leave));
        assert_eq!(PerturbMsg::join(1).kind(), Ok(PerturbKind::Join));
        let bad = PerturbMsg {
            kind: 7,
            ..PerturbMsg::default()
        };
        assert_eq!(bad.kind(), Err(7));
        for s in PerturbStatus::ALL {
            assert_eq!(PerturbStatus::from_wire(s as u32), Ok(s));
        }
        assert_eq!(PerturbStatus::from_wire(99), Err(99));
    }

    #[test]
    fn monotonic_clock_advances() {
        let a = monotonic_ns();
        let b = monotonic_ns();
        assert!(a > 0 && b >= a);
    }
}
