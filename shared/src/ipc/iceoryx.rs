//! The iceoryx2 setup every fleet process shares: the service flavour, the configuration of one
//! fleet (its prefix) and iceoryx2's own log level.

use super::{valid_token, IpcError};
use iceoryx2::config::Config;
use iceoryx2::prelude::{FileName, LogLevel, SemanticString};
use iceoryx2::service::ipc;
use std::sync::Once;
use std::time::Duration;

/// The iceoryx2 service flavour used by every fleet process: inter-process, single-threaded ports.
pub type Service = ipc::Service;

/// Sets iceoryx2's own log level once per process.
///
/// iceoryx2 prints to stderr through its own logger, outside `tracing`. Its `warn` level reports
/// things this layer already handles and reports itself (dead nodes cleaned up, services being
/// created concurrently), and its failures are returned to us as errors that we wrap in
/// [`IpcError`] and log via `tracing`. So the default here is `Error`: only iceoryx2-internal
/// faults reach the terminal. `IOX2_LOG_LEVEL=trace|debug|info|warn|error|fatal` overrides it
/// for debugging iceoryx2 itself.
pub fn init_iceoryx2_logging() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| iceoryx2::prelude::set_log_level_from_env_or(LogLevel::Error));
}

/// The iceoryx2 configuration of one fleet: defaults, except `global.prefix`, which iceoryx2
/// prepends to every file it creates in `/dev/shm` and `/tmp/iceoryx2`. Processes with
/// different prefixes cannot see each other's nodes or services.
///
/// Built from `Config::default()` rather than `Config::global_config()` on purpose: the latter
/// reads `/etc/iceoryx2` and `~/.config/iceoryx2`, and a fleet must not change behaviour with
/// whatever a machine has lying around there.
pub fn config(prefix: &str) -> Result<Config, IpcError> {
    let invalid = || IpcError::InvalidPrefix {
        prefix: prefix.to_owned(),
    };
    if !valid_token(prefix) {
        return Err(invalid());
    }
    let mut config = Config::default();
    config.global.prefix = FileName::new(prefix.as_bytes()).map_err(|_| invalid())?;
    // How long `open_or_create` waits for a service that another process is creating. The
    // default 1 s ran out on a loaded machine (load ~8, six processes starting at once): the
    // plant failed with "cannot open or create service …/poses: DoesNotExist" while an agent,
    // preempted, was still creating it. Only a creator killed mid-creation makes this wait.
    config.global.creation_timeout = CREATION_TIMEOUT;
    // iceoryx2 looks for dead nodes on its own at every node creation and destruction (a
    // listing of every node's details) and at every service open (the details of every node
    // of the service): in a fleet of n, O(n²) details reads at start and again at exit, about
    // 2 s of a 64-robot fleet's start and exit. The fleet does it itself, once per process
    // and at a few system calls per node: `create_node` and `release_prefix` (see
    // `node::cleanup_dead_nodes` and `directory.rs`).
    config.global.node.cleanup_dead_nodes_on_creation = false;
    config.global.node.cleanup_dead_nodes_on_destruction = false;
    config.global.service.cleanup_dead_nodes_on_open = false;
    Ok(config)
}

/// See [`config`].
pub const CREATION_TIMEOUT: Duration = Duration::from_secs(5);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn config_sets_prefix_and_rejects_bad_ones() {
        let cfg = config("fmtest_1").expect("valid prefix");
        assert_eq!(cfg.global.prefix.as_bytes(), b"fmtest_1");
        assert!(matches!(config("a/b"), Err(IpcError::InvalidPrefix { .. })));
        assert!(matches!(config(""), Err(IpcError::InvalidPrefix { .. })));
    }
}
