//! A run directory: run.csv, paths.png, errors.png and summary.txt, written the same way by the
//! in-process run and by the fleet's recorder.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use super::{plot, AppliedDisturbance, CsvWriter, RecordError, SafetySpec, StepRow, Summary};

/// Extra run.csv columns after the schema's own (the fleet's deadline misses and latency).
#[derive(Clone, Debug, Default)]
pub struct Extras {
    /// Column names.
    pub names: Vec<String>,
    /// One value per column for every row, in row order.
    pub values: Vec<Vec<f64>>,
}

/// What [`write_run`] wrote.
#[derive(Debug)]
pub struct RunFiles {
    /// run.csv.
    pub csv: PathBuf,
    /// paths.png (Fig. 1).
    pub paths: PathBuf,
    /// errors.png (Fig. 2).
    pub errors: PathBuf,
    /// summary.txt.
    pub summary: PathBuf,
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> RecordError + '_ {
    move |source| RecordError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Writes run.csv to `dir`, first as `run.csv.partial`, renamed once complete, so a crash
/// never leaves a truncated file under the final name.
pub fn write_csv(
    dir: &Path,
    rows: &[StepRow],
    safety: &SafetySpec,
    extras: &Extras,
) -> Result<PathBuf, RecordError> {
    let final_path = dir.join("run.csv");
    let partial = dir.join("run.csv.partial");
    let file = File::create(&partial).map_err(io_err(&partial))?;
    let mut w =
        CsvWriter::new(BufWriter::new(file), safety, &extras.names).map_err(io_err(&partial))?;
    for (i, row) in rows.iter().enumerate() {
        let ex = extras.values.get(i).map_or(&[][..], Vec::as_slice);
        w.write_row(row, ex).map_err(io_err(&partial))?;
    }
    let mut inner = w.into_inner().map_err(io_err(&partial))?;
    inner.flush().map_err(io_err(&partial))?;
    drop(inner);
    std::fs::rename(&partial, &final_path).map_err(io_err(&final_path))?;
    Ok(final_path)
}

/// Writes the whole run directory and returns the files and the run's summary (with its
/// safety report against `safety`).
pub fn write_run(
    dir: &Path,
    rows: &[StepRow],
    safety: &SafetySpec,
    extras: &Extras,
    disturbances: &[AppliedDisturbance],
    clamps_v: Vec<u64>,
    clamps_w: Vec<u64>,
    time_out: Option<Vec<f64>>,
) -> Result<(RunFiles, Summary), RecordError> {
    std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    let csv = write_csv(dir, rows, safety, extras)?;
    let paths = dir.join("paths.png");
    plot::plot_paths(&paths, rows, disturbances)?;
    let errors = dir.join("errors.png");
    plot::plot_errors(&errors, rows, disturbances)?;
    let mut summary =
        Summary::new(rows, disturbances, clamps_v, clamps_w).with_safety(rows, safety);
    if let Some(t) = time_out {
        summary = summary.with_time_out(t);
    }
    let summary_path = dir.join("summary.txt");
    std::fs::write(&summary_path, summary.to_string()).map_err(io_err(&summary_path))?;
    Ok((
        RunFiles {
            csv,
            paths,
            errors,
            summary: summary_path,
        },
        summary,
    ))
}
