//! The in-process run: the whole fleet in one process, as fast as it goes.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use formation::app::Loaded;
use formation::membership::{state_column_names, TimeOut};
use formation::record::output::{write_run, Extras};
use formation::record::AppliedDisturbance;
use formation::sim::run_in_process_members;
use indicatif::{ProgressBar, ProgressStyle};

/// Runs `loaded` to its end and writes the run directory `out`.
pub fn run(loaded: Loaded, out: PathBuf) -> anyhow::Result<()> {
    let Loaded {
        scenario,
        model,
        plant,
    } = loaded;
    let steps = scenario.steps();
    let bar = ProgressBar::new(steps + 1);
    bar.set_style(
        ProgressStyle::with_template("{prefix} [{bar:40}] {pos}/{len} steps ({eta})")
            .context("progress bar template")?
            .progress_chars("=> "),
    );
    bar.set_prefix(scenario.name.clone());
    let mut rows = Vec::with_capacity(usize::try_from(steps + 1).unwrap_or(0));
    // Only a scenario with membership changes gets the state columns, so every other run.csv
    // keeps its bytes.
    let scripted = !scenario.membership.is_empty();
    let mut extras = Extras::default();
    if scripted {
        extras.names = state_column_names(model.n());
    }
    let mut time_out = TimeOut::new(model.n());
    let started = Instant::now();
    let end = run_in_process_members(
        &model,
        plant,
        &scenario.disturbances,
        &scenario.membership,
        steps,
        |row, _raw, states| {
            if row.k % 256 == 0 {
                bar.set_position(row.k);
            }
            if scripted {
                extras
                    .values
                    .push(states.iter().map(|&s| f64::from(s as u32)).collect());
            }
            time_out.add(states.iter().copied());
            rows.push(row);
        },
    );
    bar.finish_and_clear();
    let elapsed = started.elapsed();
    tracing::info!(
        "{} steps of {} agents in {:.3} s ({:.0} steps/s)",
        steps + 1,
        model.n(),
        elapsed.as_secs_f64(),
        (steps + 1) as f64 / elapsed.as_secs_f64().max(1e-9)
    );
    let disturbances: Vec<AppliedDisturbance> = scenario
        .disturbances
        .iter()
        .map(|d| AppliedDisturbance {
            t: model.t(d.step),
            agent: d.agent,
        })
        .collect();
    let (files, summary) = write_run(
        &out,
        &rows,
        &scenario.safety,
        &extras,
        &disturbances,
        end.clamps_v,
        end.clamps_w,
        scripted.then(|| time_out.seconds(model.h)),
    )
    .with_context(|| format!("writing the run to {}", out.display()))?;
    formation::app::print_line(&summary);
    formation::app::print_line(format_args!("run recorded in {}", out.display()));
    for f in [&files.csv, &files.paths, &files.errors, &files.summary] {
        formation::app::print_line(format_args!("  {}", f.display()));
    }
    Ok(())
}
