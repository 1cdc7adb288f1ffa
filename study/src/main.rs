//! `formation-study`: see `formation-study --help`.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use clap::Parser;
use formation::app;
use formation_study::{execute, figures, metrics, output, prepare_all, Study, StudyError};
use indicatif::{ProgressBar, ProgressStyle};

/// Runs a parameter study of the formation law: every combination of the study file's axes
/// (and random starts) as an in-process run, in parallel, into results.csv, summary.md and
/// figures.
#[derive(Debug, Parser)]
#[command(name = "formation-study", version)]
struct Cli {
    /// Study file (TOML), e.g. studies/coupling-l.toml.
    study: PathBuf,

    /// Output directory [default: runs/study-<study name>].
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,

    /// Worker threads [default: one per core].
    #[arg(long, short = 'j', value_name = "N")]
    jobs: Option<usize>,

    /// Print the run count and the time estimate, then exit without running.
    #[arg(long)]
    dry_run: bool,

    /// Write results.csv and summary.md only, no figures.
    #[arg(long)]
    no_figures: bool,
}

fn main() {
    app::init_logging();
    let cli = Cli::parse();
    if let Err(e) = run(cli) {
        let code = e
            .downcast_ref::<StudyError>()
            .map_or(1, StudyError::exit_code);
        eprintln!("formation-study: error: {e:#}");
        std::process::exit(code);
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    let study = Study::load(&cli.study)?;
    if cli.jobs == Some(0) {
        return Err(anyhow::Error::new(StudyError::Invalid {
            origin: "--jobs".into(),
            field: "N".into(),
            message: "must be ≥ 1, got 0".into(),
        }));
    }
    let threads = cli
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let prepared = prepare_all(&study)?;
    let starts = study.starts.map_or(1, |s| s.count);
    // One run alone, timed, for the estimate; its result is recomputed with the others.
    let pilot = Instant::now();
    metrics::run(&prepared[0], study.tolerance)?;
    let per_run = pilot.elapsed().as_secs_f64();
    let estimate = per_run * prepared.len() as f64 / threads as f64;
    println!(
        "study {}: {} runs ({} parameter point(s) × {} start(s)) of {} on {threads} thread(s); \
         one run took {:.1} ms, so ≈ {:.1} s",
        study.name,
        prepared.len(),
        study.points(),
        starts,
        study.scenario_path.display(),
        per_run * 1e3,
        estimate
    );
    if cli.dry_run {
        return Ok(());
    }
    let out = cli
        .out
        .clone()
        .unwrap_or_else(|| ["runs", &format!("study-{}", study.name)].iter().collect());
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;

    let bar = ProgressBar::new(prepared.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{prefix} [{bar:40}] {pos}/{len} runs ({per_sec}, ETA {eta})")
            .context("progress bar template")?
            .progress_chars("=> "),
    );
    bar.set_prefix(study.name.clone());
    let outcome = execute(&study, &prepared, threads, &|| bar.inc(1))?;
    bar.finish_and_clear();
    let n = outcome.results.len();
    println!(
        "{n} runs in {:.2} s on {} thread(s): {:.1} runs/s, {:.2} ms per run ({:.2} ms of one \
         thread per run)",
        outcome.elapsed.as_secs_f64(),
        outcome.threads,
        outcome.runs_per_s(),
        outcome.elapsed.as_secs_f64() * 1e3 / n as f64,
        outcome.elapsed.as_secs_f64() * 1e3 * outcome.threads as f64 / n as f64
    );
    let csv = output::write(
        &out,
        "results.csv",
        &output::results_csv(&study, &outcome.results),
    )?;
    let figs = if cli.no_figures {
        Vec::new()
    } else {
        figures::draw(&out, &study, &outcome.results)?
    };
    let md = output::write(
        &out,
        "summary.md",
        &output::summary_md(&study, &outcome, &figs),
    )?;
    let collided = outcome
        .results
        .iter()
        .filter(|r| !r.safety.collisions.is_empty())
        .count();
    let converged = outcome.results.iter().filter(|r| r.converged).count();
    println!("converged: {converged}/{n}; runs with a collision: {collided}/{n}");
    println!("study written to {}", out.display());
    println!("  {}", csv.display());
    println!("  {}", md.display());
    for f in figs {
        println!("  {}", out.join(f).display());
    }
    Ok(())
}
