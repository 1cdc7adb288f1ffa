//! `formation-bridge`: see `formation-bridge --help`.

use clap::Parser;
use formation::app::{self, AppError};
use formation_bridge::bridge::{self, Options};
use formation_bridge::cli::Cli;

fn main() {
    // Zenoh reports every session and link at `info`; the bridge says what matters itself.
    app::init_logging_with_default("info,zenoh=warn");
    let cli = Cli::parse();
    if let Err(e) = run(cli) {
        tracing::error!("{e:#}");
        let code = e.downcast_ref::<AppError>().map_or(1, AppError::exit_code);
        std::process::exit(code);
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    let loaded = app::load(&cli.scenario)?;
    let spec = app::fleet_spec(&loaded, cli.run.as_deref(), cli.prefix.as_deref())?;
    bridge::run(Options {
        spec,
        listen: cli.listen,
        connect: cli.connect,
        export: cli.export,
        import: cli.import,
        stats_json: cli.stats_json,
        zenoh_config: cli.zenoh_config,
    })
}
