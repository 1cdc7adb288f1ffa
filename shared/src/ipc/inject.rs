//! Fault injection: a participant that publishes exactly what it is given on the poses,
//! commands and perturb channels of a run, without stamping or checking anything.
//!
//! It exists for the process tests of the receivers' defences (non-finite values,
//! out-of-range steps, foreign hashes): a well-behaved port cannot send such samples. It is
//! an ordinary iceoryx2 participant of the run, so it can only do what any process of the
//! fleet's user could do anyway.

use super::{
    boxed, create_node, io_err, open_commands, open_poses, perturb_sender, port_err,
    publisher_with_notifier, Channel, FleetSpec, IpcError, Service, ServiceKind, ServiceLimits,
};
use crate::msg::{CommandMsg, PerturbMsg, PoseStateEntry, PosesHeader};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::Node;
use std::time::{Duration, Instant};

/// Raw publishers on a run's channels (see the module documentation).
pub struct Injector {
    // Ports before the node: fields drop in declaration order.
    poses_sub: Subscriber<Service, [PoseStateEntry], PosesHeader>,
    poses_pub: Publisher<Service, [PoseStateEntry], PosesHeader>,
    poses_notifier: Notifier<Service>,
    cmd_pub: Publisher<Service, CommandMsg, ()>,
    cmd_notifier: Notifier<Service>,
    perturb_pub: Publisher<Service, PerturbMsg, ()>,
    perturb_notifier: Notifier<Service>,
    _node: Node<Service>,
    names: [String; 3],
}

impl Injector {
    /// Joins the run of `spec` (same limits as every port) with publishers on poses,
    /// commands and perturb, and a subscriber on poses to follow the plant's step.
    pub fn create(spec: &FleetSpec) -> Result<Self, IpcError> {
        let node = create_node(spec, "injector")?;
        let lim = ServiceLimits::for_fleet(spec.n);
        let names = [
            spec.name(Channel::Poses, ServiceKind::Data),
            spec.name(Channel::Commands, ServiceKind::Data),
            spec.name(Channel::Perturb, ServiceKind::Data),
        ];
        let poses = open_poses(&node, &names[0], &lim)?;
        let poses_sub = poses
            .subscriber_builder()
            .buffer_size(1)
            .create()
            .map_err(|e| port_err("subscriber", &names[0])(boxed(e)))?;
        let (poses_pub, poses_notifier) = publisher_with_notifier(
            &node,
            spec,
            Channel::Poses,
            &lim,
            poses
                .publisher_builder()
                .initial_max_slice_len(spec.n as usize),
        )?;
        let (cmd_pub, cmd_notifier) = publisher_with_notifier(
            &node,
            spec,
            Channel::Commands,
            &lim,
            open_commands(&node, &names[1], &lim)?.publisher_builder(),
        )?;
        let (perturb_pub, perturb_notifier) = perturb_sender(&node, spec, &lim)?;
        Ok(Self {
            poses_sub,
            poses_pub,
            poses_notifier,
            cmd_pub,
            cmd_notifier,
            perturb_pub,
            perturb_notifier,
            _node: node,
            names,
        })
    }

    /// The step of the newest poses sample the plant published, waiting up to `timeout`
    /// (polling: this is a test tool, not a loop that must not spin).
    pub fn current_step(&mut self, timeout: Duration) -> Result<Option<u64>, IpcError> {
        let end = Instant::now() + timeout;
        let mut newest = None;
        loop {
            while let Some(s) = self
                .poses_sub
                .receive()
                .map_err(|e| io_err("receive", &self.names[0])(boxed(e)))?
            {
                newest = newest.max(Some(s.user_header().k));
            }
            if newest.is_some() || Instant::now() >= end {
                return Ok(newest);
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Publishes a poses sample as given and wakes the agents.
    pub fn poses(&mut self, header: PosesHeader, poses: &[PoseStateEntry]) -> Result<(), IpcError> {
        let s = self
            .poses_pub
            .loan_slice_uninit(poses.len())
            .map_err(|e| io_err("loan", &self.names[0])(boxed(e)))?;
        let mut s = s;
        *s.user_header_mut() = header;
        s.write_from_slice(poses)
            .send()
            .map_err(|e| io_err("send", &self.names[0])(boxed(e)))?;
        self.poses_notifier
            .notify()
            .map_err(|e| io_err("notify", &self.names[0])(boxed(e)))?;
        Ok(())
    }

    /// Publishes a command as given and wakes the plant.
    pub fn command(&mut self, cmd: CommandMsg) -> Result<(), IpcError> {
        self.cmd_pub
            .send_copy(cmd)
            .map_err(|e| io_err("send", &self.names[1])(boxed(e)))?;
        self.cmd_notifier
            .notify()
            .map_err(|e| io_err("notify", &self.names[1])(boxed(e)))?;
        Ok(())
    }

    /// Publishes a perturb request as given (no hash or time stamped) and wakes the plant.
    pub fn perturb(&mut self, p: PerturbMsg) -> Result<(), IpcError> {
        self.perturb_pub
            .send_copy(p)
            .map_err(|e| io_err("send", &self.names[2])(boxed(e)))?;
        self.perturb_notifier
            .notify()
            .map_err(|e| io_err("notify", &self.names[2])(boxed(e)))?;
        Ok(())
    }
}
