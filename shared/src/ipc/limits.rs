//! How many nodes, ports and buffered samples each service of a run allows, derived from the
//! fleet size so that every participant asks for the same.

use super::Channel;

/// Largest fleet the limits are validated for; beyond it the `/dev/shm` footprint of the poses
/// service (quadratic in n) stops being negligible.
pub const MAX_FLEET: u32 = 256;

/// Limits of one pub-sub service and its paired event service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ChannelLimits {
    /// Publishers (and notifiers on the event service).
    pub max_publishers: usize,
    /// Subscribers (and listeners on the event service).
    pub max_subscribers: usize,
    /// Largest receive buffer a subscriber may ask for, in samples per publisher.
    pub max_buffer: usize,
    /// Samples a late subscriber receives on connect.
    pub history: usize,
}

/// Service limits of a whole run, derived from the fleet size.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ServiceLimits {
    /// Fleet size n.
    pub n: u32,
    /// Nodes that may open any one service.
    pub max_nodes: usize,
    /// Poses channel.
    pub poses: ChannelLimits,
    /// Commands channel.
    pub commands: ChannelLimits,
    /// Perturb channel.
    pub perturb: ChannelLimits,
    /// Perturb reply channel.
    pub perturb_reply: ChannelLimits,
    /// Telemetry channel.
    pub telemetry: ChannelLimits,
    /// Progress channel (recorders → plant).
    pub progress: ChannelLimits,
    /// Receive buffer of an agent on poses: it only ever wants the newest.
    pub agent_poses_buffer: usize,
    /// Receive buffer of the plant on commands, per agent.
    pub plant_commands_buffer: usize,
    /// Receive buffer of the monitor on poses, commands and telemetry.
    pub monitor_buffer: usize,
}

/// Telemetry samples a recorder may lag behind the plant before it loses one.
pub const TELEMETRY_BUFFER: usize = 4096;

/// Room beyond the roles we know of: a second monitor, a debugging tool. Only on the sides a
/// client may take (subscribers everywhere, publishers on perturb and progress).
const SPARE: usize = 2;

/// One publisher more than a channel's owners: a process replacing one of them (a restarted
/// agent or plant) while its dead predecessor's port is not yet reclaimed. A sample from it
/// is applied only once the predecessor is gone (see `sender.rs`).
const REPLACING: usize = 1;

impl ServiceLimits {
    /// Limits for a fleet of `n` robots, one plant and one monitor: [`SPARE`] extra
    /// subscribers everywhere and publishers where a client may publish (perturb, progress),
    /// [`REPLACING`] extra publishers where only the fleet publishes (docs/messages.md has the
    /// room this leaves, measured by `shared/tests/service_limits.rs`).
    pub fn for_fleet(n: u32) -> Self {
        let n_us = n as usize;
        // The monitor's buffer bounds how many steps it may lag before it loses data; the data
        // segment the plant preallocates grows with max_subscribers × max_buffer, so it stays
        // modest on the quadratic poses service and larger on the small telemetry service.
        let monitor_buffer = 16;
        // A bridge (`formation-bridge`) is one more node with one port on every service, plus
        // one command publisher and one poses subscriber per remote agent it stands in for:
        // those replace the remote agents' own ports, so they fit in the agents' share.
        Self {
            n,
            max_nodes: n_us + 3 + SPARE,
            // The plant, or in its place a replay or a bridge importing a remote plant's poses.
            poses: ChannelLimits {
                max_publishers: 1 + REPLACING,
                max_subscribers: n_us + 2 + SPARE,
                max_buffer: monitor_buffer,
                history: 1,
            },
            // One controller per robot (an agent, or a bridge's stand-in for a remote one).
            commands: ChannelLimits {
                max_publishers: n_us + REPLACING,
                max_subscribers: 3 + SPARE,
                max_buffer: monitor_buffer,
                history: 0,
            },
            // Every monitor (record, watch, serve) and perturb client has a publisher here.
            perturb: ChannelLimits {
                max_publishers: 2 + SPARE,
                max_subscribers: 2 + SPARE,
                max_buffer: 64,
                history: 0,
            },
            // The plant answers; every perturb client may wait for its answer.
            perturb_reply: ChannelLimits {
                max_publishers: 1 + REPLACING,
                max_subscribers: 2 + SPARE,
                max_buffer: 64,
                history: 0,
            },
            telemetry: ChannelLimits {
                max_publishers: 1 + REPLACING,
                max_subscribers: 2 + SPARE,
                // The recorder must keep every step of a lockstep run, which goes as fast as
                // the fleet allows; 4096 steps of slack (272 B per sample at n = 4, 3.6 kB at
                // n = 64) absorb a recorder descheduled for a while on a loaded machine.
                max_buffer: TELEMETRY_BUFFER,
                history: 1,
            },
            progress: ChannelLimits {
                max_publishers: 2 + SPARE,
                max_subscribers: 1 + SPARE,
                max_buffer: 8,
                history: 0,
            },
            agent_poses_buffer: 2,
            plant_commands_buffer: 4,
            monitor_buffer,
        }
    }

    /// The limits of `channel`.
    pub fn of(&self, channel: Channel) -> &ChannelLimits {
        match channel {
            Channel::Poses => &self.poses,
            Channel::Commands => &self.commands,
            Channel::Perturb => &self.perturb,
            Channel::PerturbReply => &self.perturb_reply,
            Channel::Telemetry => &self.telemetry,
            Channel::Progress => &self.progress,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limits_fit_a_fleet_of_64_plus_monitor() {
        let l = ServiceLimits::for_fleet(64);
        assert!(l.poses.max_subscribers > 64 + 1);
        assert!(l.commands.max_publishers > 64);
        assert!(l.max_nodes > 64 + 2);
        assert!(l.agent_poses_buffer <= l.poses.max_buffer);
        assert!(l.plant_commands_buffer <= l.commands.max_buffer);
        assert!(l.monitor_buffer <= l.poses.max_buffer);
        assert!(l.monitor_buffer <= l.telemetry.max_buffer);
    }
}
