//! `formation-plant`: see `formation-plant --help`.

use clap::Parser;
use formation::app::{self, AppError};
use formation_plant::cli::Cli;

fn main() {
    app::init_logging();
    let cli = Cli::parse();
    if let Err(e) = run(cli) {
        let code = e.downcast_ref::<AppError>().map_or(1, AppError::exit_code);
        eprintln!("formation-plant: error: {e:#}");
        std::process::exit(code);
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    let loaded = app::load(&cli.scenario)?;
    app::vet(&loaded, cli.allow_violations)?;
    if cli.in_process {
        let out = cli
            .out
            .clone()
            .unwrap_or_else(|| ["runs", &loaded.scenario.name].iter().collect());
        return formation_plant::in_process::run(loaded, out);
    }
    anyhow::bail!("fleet mode is not available yet; use --in-process")
}
