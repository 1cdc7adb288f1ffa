//! Why samples were rejected: counted per service and reason, the first of each logged.
//!
//! A rate limit by count (1st, 2nd, 4th, … occurrence) hid whole reasons when another one
//! was frequent; here every (service, reason) pair is logged at `warn` once, with its detail,
//! and the end report lists every pair with its count.

use std::fmt;

/// Why a sample was dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Reason {
    /// Another scenario hash: a stale or foreign fleet on the same services.
    ForeignScenario,
    /// A slice whose header `n` or length is not the fleet's.
    WrongLength,
    /// A step not newer than the last accepted one (poses, telemetry, a monitor's commands).
    StaleStep,
    /// A second command of one robot for the open step.
    Duplicate,
    /// A command for a step the plant has not opened yet.
    FutureStep,
    /// A command for an earlier step that arrived after its step was closed.
    Late,
    /// A step beyond the scenario's last.
    BeyondLastStep,
    /// A NaN or infinite value.
    NonFinite,
    /// An agent id not below the fleet's n.
    UnknownAgent,
    /// A perturb kind that is neither by nor to.
    UnknownKind,
    /// A repositioning larger than the plant's bound.
    OverTheBound,
    /// A command from a publisher that is not the robot's controller.
    NotFromController,
    /// Poses from a publisher that is not the fleet's plant.
    NotFromPlant,
    /// A perturb request to a plant that repositions nothing.
    NotSupported,
    /// A poses entry whose membership state is none of the documented ones.
    UnknownState,
}

impl Reason {
    /// How the end report names it.
    pub fn label(self) -> &'static str {
        match self {
            Reason::ForeignScenario => "foreign scenario",
            Reason::WrongLength => "wrong length",
            Reason::StaleStep => "stale step",
            Reason::Duplicate => "duplicate",
            Reason::FutureStep => "future step",
            Reason::Late => "late",
            Reason::BeyondLastStep => "beyond the last step",
            Reason::NonFinite => "non-finite",
            Reason::UnknownAgent => "unknown agent",
            Reason::UnknownKind => "unknown kind",
            Reason::OverTheBound => "over the bound",
            Reason::NotFromController => "not from the robot's controller",
            Reason::NotFromPlant => "not from the plant",
            Reason::NotSupported => "not supported",
            Reason::UnknownState => "unknown membership state",
        }
    }
}

/// Rejections of one port set, per service and reason; every counter only grows.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RejectStats {
    // (service, reason, count), in order of first occurrence: a handful of entries at most.
    counts: Vec<(String, Reason, u64)>,
    /// Newer samples skipped because an even newer one was already buffered (not a
    /// rejection: the sample was fine, just overtaken).
    pub superseded: u64,
    /// Scenario hash of the last sample rejected as foreign, so a tool can name the scenario
    /// the other fleet runs.
    pub last_foreign_hash: Option<u64>,
}

impl RejectStats {
    /// Counts a rejection; the first of each (service, reason) is logged at `warn` with its
    /// detail, later ones at `debug`.
    pub fn reject(&mut self, reason: Reason, service: &str, detail: fmt::Arguments) {
        let label = reason.label();
        match self
            .counts
            .iter_mut()
            .find(|(s, r, _)| *r == reason && s == service)
        {
            Some((_, _, count)) => {
                *count += 1;
                tracing::debug!(
                    service,
                    count = *count,
                    "rejected sample ({label}): {detail}"
                );
            }
            None => {
                self.counts.push((service.to_owned(), reason, 1));
                tracing::warn!(
                    service,
                    "rejected sample ({label}): {detail} (first of its kind; the end report \
                     counts the rest)"
                );
            }
        }
    }

    /// Rejections for `reason` over every service.
    pub fn count(&self, reason: Reason) -> u64 {
        self.counts
            .iter()
            .filter(|(_, r, _)| *r == reason)
            .map(|(_, _, c)| c)
            .sum()
    }

    /// Rejections for `reason` on `service`.
    pub fn count_on(&self, service: &str, reason: Reason) -> u64 {
        self.counts
            .iter()
            .find(|(s, r, _)| *r == reason && s == service)
            .map_or(0, |(_, _, c)| *c)
    }

    /// Whether nothing was rejected.
    pub fn is_empty(&self) -> bool {
        self.counts.is_empty()
    }

    /// Every (service, reason, count), services in order of their first rejection.
    pub fn iter(&self) -> impl Iterator<Item = (&str, Reason, u64)> {
        self.counts.iter().map(|(s, r, c)| (s.as_str(), *r, *c))
    }
}

impl fmt::Display for RejectStats {
    /// `none`, or per service its counts by reason:
    /// `formation/r/commands: 2 non-finite, 1 late; formation/r/perturb: 1 over the bound`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.counts.is_empty() {
            return f.write_str("none");
        }
        let mut services: Vec<&str> = Vec::new();
        for (s, _, _) in &self.counts {
            if !services.contains(&s.as_str()) {
                services.push(s);
            }
        }
        for (i, service) in services.iter().enumerate() {
            if i > 0 {
                f.write_str("; ")?;
            }
            write!(f, "{service}: ")?;
            let mut reasons: Vec<(Reason, u64)> = self
                .counts
                .iter()
                .filter(|(s, _, _)| s == service)
                .map(|(_, r, c)| (*r, *c))
                .collect();
            reasons.sort();
            for (j, (reason, count)) in reasons.into_iter().enumerate() {
                if j > 0 {
                    f.write_str(", ")?;
                }
                write!(f, "{count} {}", reason.label())?;
                if reason == Reason::ForeignScenario {
                    if let Some(h) = self.last_foreign_hash {
                        write!(f, " (last hash {h:#018x})")?;
                    }
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_read_per_service_and_reason() {
        let mut s = RejectStats::default();
        assert_eq!(s.to_string(), "none");
        s.reject(Reason::Late, "a/commands", format_args!("x"));
        s.reject(Reason::NonFinite, "a/commands", format_args!("x"));
        s.reject(Reason::NonFinite, "a/commands", format_args!("x"));
        s.reject(Reason::OverTheBound, "a/perturb", format_args!("x"));
        s.reject(Reason::NonFinite, "a/perturb", format_args!("x"));
        assert_eq!(
            s.to_string(),
            "a/commands: 1 late, 2 non-finite; a/perturb: 1 non-finite, 1 over the bound"
        );
        assert_eq!(s.count(Reason::NonFinite), 3);
        assert_eq!(s.count_on("a/perturb", Reason::NonFinite), 1);
        assert_eq!(s.count(Reason::Duplicate), 0);
        s.last_foreign_hash = Some(0xab);
        s.reject(Reason::ForeignScenario, "a/poses", format_args!("x"));
        assert!(s
            .to_string()
            .ends_with("a/poses: 1 foreign scenario (last hash 0x00000000000000ab)"));
    }
}
