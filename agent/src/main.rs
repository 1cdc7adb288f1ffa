//! `formation-agent`: see `formation-agent --help`.

use clap::Parser;
use formation::app::{self, AppError};

// Counts the process's heap allocations for its loop window's report (--stats-json).
#[global_allocator]
static ALLOCATOR: &formation::stats::StatsAlloc<std::alloc::System> =
    &formation::stats::INSTRUMENTED_SYSTEM;

fn main() {
    app::init_logging();
    if let Err(e) = formation_agent::run(formation_agent::Cli::parse()) {
        let code = e.downcast_ref::<AppError>().map_or(1, AppError::exit_code);
        app::eprint_line(format_args!("formation-agent: error: {e:#}"));
        std::process::exit(code);
    }
}
