//! Command line of `formation-bridge`.

use formation::ipc::Channel;
use std::path::PathBuf;

/// Stretches one fleet over a network: forwards its iceoryx2 services (poses, commands,
/// perturb, telemetry) between this host and the other hosts' bridges through Zenoh, byte
/// for byte. Run one bridge per host and run; plant, agents and monitors are unchanged and
/// cannot tell a remote peer from a local one. Runs until SIGINT or SIGTERM.
#[derive(Debug, clap::Parser)]
#[command(name = "formation-bridge", version)]
pub struct Cli {
    /// Scenario file (TOML): the same file the fleet runs (gives n, hence the services' sizes).
    #[arg(long, value_name = "FILE")]
    pub scenario: PathBuf,

    /// Fleet run name [default: the scenario's name]; every host of the fleet uses the same.
    #[arg(long, value_name = "NAME")]
    pub run: Option<String>,

    /// iceoryx2 resource prefix of this host's part of the fleet [env: FORMATION_PREFIX,
    /// default: formation_].
    #[arg(long, value_name = "PREFIX")]
    pub prefix: Option<String>,

    /// Zenoh endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable).
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,

    /// Zenoh endpoint of another host's bridge, e.g. tcp/10.0.0.1:7447 (repeatable). Retried
    /// until it answers, and again whenever the link is lost.
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,

    /// Channels whose local samples are sent to the other hosts: a comma list of poses,
    /// commands, perturb, telemetry, or `all`, or `none`.
    #[arg(long, value_name = "LIST", default_value = "all", value_parser = parse_channels)]
    pub export: Channels,

    /// Channels whose samples from other hosts are published on this host (same syntax).
    #[arg(long, value_name = "LIST", default_value = "all", value_parser = parse_channels)]
    pub import: Channels,

    /// Writes counts and latency percentiles per channel to FILE (JSON) when the bridge exits.
    #[arg(long, value_name = "FILE")]
    pub stats_json: Option<PathBuf>,

    /// Zenoh configuration file (JSON5) to start from; --listen and --connect override its
    /// endpoints. Without it multicast scouting is off: peers are the endpoints given.
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
}

/// A set of channels, in [`Channel::BRIDGED`] order.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Channels(pub Vec<Channel>);

impl Channels {
    /// Whether `c` is in the set.
    pub fn contains(&self, c: Channel) -> bool {
        self.0.contains(&c)
    }

    /// Names, for messages and the stats file.
    pub fn names(&self) -> Vec<String> {
        self.0.iter().map(|c| c.as_str().to_owned()).collect()
    }
}

/// Parses `all`, `none` or a comma list of channel names.
pub fn parse_channels(s: &str) -> Result<Channels, String> {
    match s.trim() {
        "all" => return Ok(Channels(Channel::BRIDGED.to_vec())),
        "none" | "" => return Ok(Channels(Vec::new())),
        _ => {}
    }
    let mut wanted = Vec::new();
    for part in s.split(',').map(str::trim) {
        let c = Channel::BRIDGED
            .into_iter()
            .find(|c| c.as_str() == part)
            .ok_or_else(|| {
                format!(
                    "unknown channel {part:?}: use poses, commands, perturb, telemetry, all or none"
                )
            })?;
        wanted.push(c);
    }
    Ok(Channels(
        Channel::BRIDGED
            .into_iter()
            .filter(|c| wanted.contains(c))
            .collect(),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn channel_lists_parse_and_bad_names_are_named() {
        assert_eq!(parse_channels("all").map(|c| c.0.len()), Ok(4));
        assert_eq!(parse_channels("none").map(|c| c.0.len()), Ok(0));
        assert_eq!(
            parse_channels("telemetry, poses"),
            Ok(Channels(vec![Channel::Poses, Channel::Telemetry]))
        );
        let err = parse_channels("poses,pose").unwrap_err();
        assert!(err.contains("\"pose\""), "{err}");
    }
}
