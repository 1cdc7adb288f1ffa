//! What a plant does with a robot whose controller is late: zero-order hold, then a stop.
//! `formation-ros2 robots` plays the plant with this; the fleet plant keeps its own copy of
//! the same rule in plant/src/fleet.rs.

use crate::kinematics::Command;

/// One robot's controller as its plant sees it.
#[derive(Clone, Debug, Default)]
pub struct Hold {
    last: Command,
    consecutive_misses: u32,
    /// Steps without this controller's command, over the run.
    pub misses: u64,
    /// Whether the robot is stopped (v = ω = 0) after too many misses in a row.
    pub stopped: bool,
}

/// What changed in one step.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Change {
    /// Nothing worth a log line.
    None,
    /// The controller answered again after the robot had been stopped.
    Back,
    /// The robot was stopped in this step.
    Stopped,
}

impl Hold {
    /// The command to apply for one step: `cmd` if the controller answered, else the last
    /// one (zero-order hold) up to `stop_after` misses in a row, then v = ω = 0.
    pub fn step(&mut self, cmd: Option<Command>, stop_after: u32) -> (Command, Change) {
        match cmd {
            Some(c) => {
                let change = if self.stopped {
                    Change::Back
                } else {
                    Change::None
                };
                self.consecutive_misses = 0;
                self.stopped = false;
                self.last = c;
                (c, change)
            }
            None => {
                self.misses += 1;
                self.consecutive_misses += 1;
                if self.consecutive_misses > stop_after {
                    let change = if self.stopped {
                        Change::None
                    } else {
                        Change::Stopped
                    };
                    self.stopped = true;
                    (Command::default(), change)
                } else {
                    (self.last, Change::None)
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_silent_controller_is_held_then_stopped_then_taken_back() {
        let mut h = Hold::default();
        let c = Command::new(0.1, 0.2);
        assert_eq!(h.step(Some(c), 2), (c, Change::None));
        assert_eq!(h.step(None, 2), (c, Change::None));
        assert_eq!(h.step(None, 2), (c, Change::None));
        assert_eq!(h.step(None, 2), (Command::default(), Change::Stopped));
        assert_eq!(h.step(None, 2), (Command::default(), Change::None));
        assert!(h.stopped);
        assert_eq!(h.misses, 4);
        assert_eq!(h.step(Some(c), 2), (c, Change::Back));
        assert!(!h.stopped);
    }
}
