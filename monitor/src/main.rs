//! `formation-monitor`: see `formation-monitor --help`.

use clap::Parser;
use formation::app;
use formation_monitor::cli::{self, Cli};
use formation_monitor::MonitorError;

fn main() {
    app::init_logging();
    let cli = Cli::parse();
    let code = match cli::run(cli).map_err(anyhow::Error::from) {
        Ok(code) => code,
        Err(e) => {
            let code = e
                .downcast_ref::<MonitorError>()
                .map_or(1, MonitorError::exit_code);
            app::eprint_line(format_args!("formation-monitor: error: {e:#}"));
            code
        }
    };
    std::process::exit(code);
}
