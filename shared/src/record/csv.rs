//! run.csv: one header line, then one line per step.
//!
//! Columns, for agents i = 1..=n:
//! `t`; per agent `x_i,y_i,theta_i,v_i,w_i,x_r_i,y_r_i,theta_r_i`; `delta_i_j` for i < j
//! (i = 1..n, j = i+1..n); per agent `e_x_i,e_y_i,theta_e_i`; the safety columns (see
//! [`super::safety`]): `d_min` (smallest centre distance of any pair, m) and `collisions`
//! (pairs closer than the sum of their radii) when n ≥ 2, `outside` (robots whose disc is not
//! inside the arena) when the scenario has an arena; then the caller's extra columns.
//!
//! Every float is written with `{:?}`, Rust's shortest representation that parses back to the
//! same f64. That makes a line a pure function of the row's bits, so a multi-process run and
//! the in-process run can be compared byte for byte. Lines end in `\n`, no quoting, no spaces.
//!
//! Non-finite values would print as `NaN`/`inf`; [`CsvWriter::write_row`] refuses them and
//! [`read_csv`] rejects them, so they cannot slip into a file unnoticed.

use std::fmt::Write as _;
use std::fs;
use std::io::{self, Write};
use std::path::Path;

use super::errors::{formation_error, pairs, tracking_error};
use super::safety::{step_safety, SafetySpec};
use super::{RecordError, StepRow};

/// The safety columns of a fleet, in file order.
fn safety_names(spec: &SafetySpec) -> Vec<&'static str> {
    let mut v = Vec::new();
    if spec.n() >= 2 {
        v.extend(["d_min", "collisions"]);
    }
    if spec.arena.is_some() {
        v.push("outside");
    }
    v
}

/// Number of columns for the fleet of `spec` and `n_extra` extra columns.
pub fn column_count(spec: &SafetySpec, n_extra: usize) -> usize {
    let n_agents = spec.n();
    1 + 8 * n_agents
        + n_agents * n_agents.saturating_sub(1) / 2
        + 3 * n_agents
        + safety_names(spec).len()
        + n_extra
}

/// The column names, in file order, for the fleet of `spec`.
pub fn column_names(spec: &SafetySpec, extra_names: &[String]) -> Vec<String> {
    let n_agents = spec.n();
    let mut names = Vec::with_capacity(column_count(spec, extra_names.len()));
    names.push("t".to_string());
    for i in 1..=n_agents {
        for c in ["x", "y", "theta", "v", "w", "x_r", "y_r", "theta_r"] {
            names.push(format!("{c}_{i}"));
        }
    }
    for (i, j) in pairs(n_agents) {
        names.push(format!("delta_{}_{}", i + 1, j + 1));
    }
    for i in 1..=n_agents {
        for c in ["e_x", "e_y", "theta_e"] {
            names.push(format!("{c}_{i}"));
        }
    }
    names.extend(safety_names(spec).iter().map(|s| s.to_string()));
    names.extend(extra_names.iter().cloned());
    names
}

/// The header line, with its trailing `\n`.
pub fn header(spec: &SafetySpec, extra_names: &[String]) -> String {
    let mut s = column_names(spec, extra_names).join(",");
    s.push('\n');
    s
}

/// The values of one line, in column order; the safety columns are those of `spec`.
///
/// # Panics
/// If `row.commands` or `row.refs` has fewer entries than `row.poses`.
pub fn row_values(row: &StepRow, spec: &SafetySpec, extras: &[f64]) -> Vec<f64> {
    let n = row.poses.len();
    let mut v = Vec::with_capacity(column_count(spec, extras.len()));
    v.push(row.t);
    for i in 0..n {
        let (p, c, r) = (&row.poses[i], &row.commands[i], &row.refs[i]);
        v.extend_from_slice(&[p.x, p.y, p.theta, c.v, c.w, r.x, r.y, r.theta]);
    }
    for (i, j) in pairs(n) {
        v.push(formation_error(row, i, j));
    }
    for i in 0..n {
        let e = tracking_error(&row.poses[i], &row.refs[i]);
        v.extend_from_slice(&[e.e_x, e.e_y, e.theta_e]);
    }
    let s = step_safety(&row.poses, spec);
    if spec.n() >= 2 {
        v.extend_from_slice(&[s.d_min, f64::from(s.collisions)]);
    }
    if spec.arena.is_some() {
        v.push(f64::from(s.outside));
    }
    v.extend_from_slice(extras);
    v
}

fn push_line(buf: &mut String, values: &[f64]) {
    for (c, x) in values.iter().enumerate() {
        if c > 0 {
            buf.push(',');
        }
        // Writing into a String cannot fail.
        let _ = write!(buf, "{x:?}");
    }
    buf.push('\n');
}

/// One data line, with its trailing `\n`; the agent count is `row.poses.len()`.
///
/// Pure and deterministic: equal rows give equal bytes on every machine. Does not check for
/// non-finite values (see [`CsvWriter::write_row`]).
///
/// # Panics
/// If `row.commands` or `row.refs` has fewer entries than `row.poses`.
pub fn format_row(row: &StepRow, spec: &SafetySpec, extras: &[f64]) -> String {
    let values = row_values(row, spec, extras);
    let mut s = String::with_capacity(values.len() * 20);
    push_line(&mut s, &values);
    s
}

/// Writes run.csv: the header on creation, then one line per [`write_row`](Self::write_row).
#[derive(Debug)]
pub struct CsvWriter<W: Write> {
    out: W,
    n_agents: usize,
    safety: SafetySpec,
    extra_names: Vec<String>,
    buf: String,
    values: Vec<f64>,
}

impl<W: Write> CsvWriter<W> {
    /// Writes the header for the fleet of `safety` (its robots and arena) and the given extra
    /// columns.
    pub fn new(mut out: W, safety: &SafetySpec, extra_names: &[String]) -> io::Result<Self> {
        out.write_all(header(safety, extra_names).as_bytes())?;
        Ok(Self {
            out,
            n_agents: safety.n(),
            safety: safety.clone(),
            extra_names: extra_names.to_vec(),
            buf: String::new(),
            values: Vec::new(),
        })
    }

    /// Appends the line of `row` (bytes equal to [`format_row`]).
    ///
    /// Fails with [`io::ErrorKind::InvalidInput`] if the row does not have `n_agents` poses,
    /// commands and references or `extras` does not match the extra columns, and with
    /// [`io::ErrorKind::InvalidData`] naming the column if any value is NaN or infinite.
    pub fn write_row(&mut self, row: &StepRow, extras: &[f64]) -> io::Result<()> {
        let n = self.n_agents;
        if row.poses.len() != n || row.commands.len() != n || row.refs.len() != n {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                format!(
                    "step {}: {} poses, {} commands, {} references for {n} agents",
                    row.k,
                    row.poses.len(),
                    row.commands.len(),
                    row.refs.len()
                ),
            ));
        }
        if extras.len() != self.extra_names.len() {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                format!(
                    "step {}: {} extra values for {} extra columns",
                    row.k,
                    extras.len(),
                    self.extra_names.len()
                ),
            ));
        }
        self.values = row_values(row, &self.safety, extras);
        if let Some(c) = self.values.iter().position(|x| !x.is_finite()) {
            let name = column_names(&self.safety, &self.extra_names).swap_remove(c);
            return Err(io::Error::new(
                io::ErrorKind::InvalidData,
                format!(
                    "step {}: {name} = {:?} is not finite",
                    row.k, self.values[c]
                ),
            ));
        }
        self.buf.clear();
        push_line(&mut self.buf, &self.values);
        self.out.write_all(self.buf.as_bytes())
    }

    /// Flushes the underlying writer.
    pub fn flush(&mut self) -> io::Result<()> {
        self.out.flush()
    }

    /// Flushes and returns the underlying writer.
    pub fn into_inner(mut self) -> io::Result<W> {
        self.out.flush()?;
        Ok(self.out)
    }
}

/// Reads a run.csv: the column names and the rows of values.
///
/// Every line must have as many fields as the header, each a finite f64.
pub fn read_csv(path: &Path) -> Result<(Vec<String>, Vec<Vec<f64>>), RecordError> {
    let text = fs::read_to_string(path).map_err(|source| RecordError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse_csv(&text).map_err(|(line, msg)| RecordError::Csv {
        path: path.to_path_buf(),
        line,
        msg,
    })
}

type ParseError = (usize, String);

fn parse_csv(text: &str) -> Result<(Vec<String>, Vec<Vec<f64>>), ParseError> {
    let mut lines = text.lines().enumerate().map(|(i, l)| (i + 1, l));
    let names: Vec<String> = match lines.next() {
        Some((_, h)) if !h.is_empty() => h.split(',').map(str::to_string).collect(),
        _ => return Err((1, "missing header".to_string())),
    };
    if let Some(c) = names.iter().position(|s| s.is_empty()) {
        return Err((1, format!("column {} has an empty name", c + 1)));
    }
    let mut rows = Vec::new();
    for (line, l) in lines {
        let mut row = Vec::with_capacity(names.len());
        for (c, field) in l.split(',').enumerate() {
            let name = names.get(c).ok_or_else(|| {
                (
                    line,
                    format!("more than the header's {} fields", names.len()),
                )
            })?;
            let x: f64 = field
                .parse()
                .map_err(|e| (line, format!("{name}: {field:?}: {e}")))?;
            if !x.is_finite() {
                return Err((line, format!("{name}: {field} is not finite")));
            }
            row.push(x);
        }
        if row.len() != names.len() {
            return Err((
                line,
                format!("{} fields, header has {}", row.len(), names.len()),
            ));
        }
        rows.push(row);
    }
    Ok((names, rows))
}

/// Rebuilds the rows of a run.csv read by [`read_csv`] (extra columns are ignored).
///
/// The file keeps no v_r, ω_r: the rebuilt references have `v = w = 0`. Step k is the row's
/// position in the file.
pub fn rows_from_csv(header: &[String], values: &[Vec<f64>]) -> Result<Vec<StepRow>, String> {
    let n = (1..)
        .take_while(|i| header.iter().any(|h| *h == format!("x_{i}")))
        .count();
    let col = |name: String| {
        header
            .iter()
            .position(|h| *h == name)
            .ok_or_else(|| format!("run.csv has no column {name}"))
    };
    let t = col("t".into())?;
    let mut cols = Vec::with_capacity(n);
    for i in 1..=n {
        let mut c = [0usize; 8];
        for (slot, name) in c
            .iter_mut()
            .zip(["x", "y", "theta", "v", "w", "x_r", "y_r", "theta_r"])
        {
            *slot = col(format!("{name}_{i}"))?;
        }
        cols.push(c);
    }
    Ok(values
        .iter()
        .enumerate()
        .map(|(k, v)| StepRow {
            k: k as u64,
            t: v[t],
            poses: cols
                .iter()
                .map(|c| crate::kinematics::Pose::new(v[c[0]], v[c[1]], v[c[2]]))
                .collect(),
            commands: cols
                .iter()
                .map(|c| crate::kinematics::Command::new(v[c[3]], v[c[4]]))
                .collect(),
            refs: cols
                .iter()
                .map(|c| crate::reference::RefSample {
                    x: v[c[5]],
                    y: v[c[6]],
                    theta: v[c[7]],
                    v: 0.0,
                    w: 0.0,
                })
                .collect(),
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::{Command, Pose};
    use crate::reference::RefSample;

    fn row(k: u64) -> StepRow {
        let t = k as f64 / 100.0;
        StepRow {
            k,
            t,
            poses: vec![Pose::new(0.1, -0.2, 3.0), Pose::new(1.0 / 3.0, 1e-7, -7.5)],
            commands: vec![Command::new(0.1, 1.7), Command::new(-0.0, 1e21)],
            refs: vec![
                RefSample {
                    x: 0.1,
                    y: -0.2,
                    theta: 3.1,
                    v: 0.05,
                    w: 0.0,
                },
                RefSample {
                    x: 0.5,
                    y: 0.25,
                    theta: -7.0,
                    v: 0.05,
                    w: 0.1,
                },
            ],
        }
    }

    #[test]
    fn header_matches_the_schema() {
        let h = header(
            &SafetySpec::epucks(3),
            &["miss_1".to_string(), "lat_1".to_string()],
        );
        let expected = "t,\
            x_1,y_1,theta_1,v_1,w_1,x_r_1,y_r_1,theta_r_1,\
            x_2,y_2,theta_2,v_2,w_2,x_r_2,y_r_2,theta_r_2,\
            x_3,y_3,theta_3,v_3,w_3,x_r_3,y_r_3,theta_r_3,\
            delta_1_2,delta_1_3,delta_2_3,\
            e_x_1,e_y_1,theta_e_1,e_x_2,e_y_2,theta_e_2,e_x_3,e_y_3,theta_e_3,\
            d_min,collisions,\
            miss_1,lat_1\n";
        assert_eq!(h, expected);
        assert_eq!(
            h.trim_end().split(',').count(),
            column_count(&SafetySpec::epucks(3), 2)
        );
        let mut arena = SafetySpec::epucks(1);
        arena.arena = Some(crate::record::safety::Arena {
            x_min: -1.0,
            x_max: 1.0,
            y_min: -1.0,
            y_max: 1.0,
        });
        assert!(header(&arena, &[]).ends_with(",theta_e_1,outside\n"));
    }

    #[test]
    fn floats_are_shortest_round_trip() {
        let line = format_row(&row(3), &SafetySpec::epucks(2), &[]);
        assert!(line.starts_with("0.03,0.1,-0.2,3.0,0.1,1.7,0.1,-0.2,3.1,"));
        assert!(line.contains(",0.3333333333333333,1e-7,-7.5,-0.0,1e21,"));
        assert!(line.ends_with('\n') && !line.contains(' '));
    }

    #[test]
    fn writer_output_is_header_plus_format_row_and_reads_back_bit_exact() {
        let extras = ["deadline_miss".to_string(), "latency_us".to_string()];
        let two = SafetySpec::epucks(2);
        let mut w = CsvWriter::new(Vec::new(), &two, &extras).expect("write to Vec");
        let mut expected = header(&two, &extras);
        for k in 0..5 {
            let ex = [k as f64, 12.5 + k as f64 / 7.0];
            w.write_row(&row(k), &ex).expect("write to Vec");
            expected.push_str(&format_row(&row(k), &two, &ex));
        }
        let bytes = w.into_inner().expect("flush Vec");
        assert_eq!(String::from_utf8(bytes).expect("utf8"), expected);

        let (names, rows) = parse_csv(&expected).expect("parse");
        assert_eq!(names, column_names(&two, &extras));
        assert_eq!(rows.len(), 5);
        for (k, r) in rows.iter().enumerate() {
            let want = row_values(&row(k as u64), &two, &[k as f64, 12.5 + k as f64 / 7.0]);
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(r), bits(&want));
        }
    }

    #[test]
    fn writer_refuses_non_finite_values_and_wrong_shapes() {
        let mut w = CsvWriter::new(Vec::new(), &SafetySpec::epucks(2), &["lat".to_string()])
            .expect("header");
        let mut bad = row(1);
        bad.poses[1].y = f64::NAN;
        let e = w.write_row(&bad, &[1.0]).expect_err("NaN must be refused");
        assert_eq!(e.kind(), io::ErrorKind::InvalidData);
        assert!(e.to_string().contains("y_2"), "{e}");
        let e = w.write_row(&row(1), &[f64::INFINITY]).expect_err("inf");
        assert!(e.to_string().contains("lat"), "{e}");
        let e = w.write_row(&row(1), &[]).expect_err("missing extra");
        assert_eq!(e.kind(), io::ErrorKind::InvalidInput);
        let mut short = row(1);
        short.refs.pop();
        let e = w.write_row(&short, &[1.0]).expect_err("missing ref");
        assert_eq!(e.kind(), io::ErrorKind::InvalidInput);
        // Nothing but the header was written.
        let out = String::from_utf8(w.into_inner().expect("flush")).expect("utf8");
        assert_eq!(out.lines().count(), 1);
    }

    #[test]
    fn parse_errors_name_the_line() {
        assert_eq!(parse_csv("").unwrap_err().0, 1);
        assert_eq!(parse_csv("t,x\n1,2\n3\n").unwrap_err().0, 3);
        assert_eq!(parse_csv("t,x\n1,2\n3,4,5\n").unwrap_err().0, 3);
        let (line, msg) = parse_csv("t,x\n1,2\n3,abc\n").unwrap_err();
        assert_eq!(line, 3);
        assert!(msg.contains('x') && msg.contains("abc"), "{msg}");
        assert_eq!(parse_csv("t,x\n1,NaN\n").unwrap_err().0, 2);
        assert_eq!(parse_csv("t,x\n1,inf\n").unwrap_err().0, 2);
        assert_eq!(parse_csv("t,x\n\n").unwrap_err().0, 2);
    }

    #[test]
    fn read_csv_reports_the_path() {
        let dir = std::env::temp_dir().join(format!("formation-csv-{}", std::process::id()));
        fs::create_dir_all(&dir).expect("temp dir");
        let p = dir.join("run.csv");
        fs::write(&p, "t,x\n0.0,1.0\n0.01,oops\n").expect("write");
        let e = read_csv(&p).expect_err("bad field");
        assert!(matches!(e, RecordError::Csv { line: 3, .. }));
        assert!(e.to_string().contains("run.csv:3"), "{e}");
        fs::write(&p, "t,x\n0.0,1.0\n").expect("write");
        let (names, rows) = read_csv(&p).expect("good file");
        assert_eq!((names.len(), rows), (2, vec![vec![0.0, 1.0]]));
        let e = read_csv(&dir.join("missing.csv")).expect_err("missing");
        assert!(matches!(e, RecordError::Io { .. }));
        let _ = fs::remove_dir_all(&dir);
    }
}
