//! Parameter paths into a scenario document, and setting them.
//!
//! A path names a value of the scenario file the way its TOML reads: `h`, `gains.l`,
//! `limits.w_max`, `agents[0].reference.a`, `agents[*].reference.period` (every agent),
//! `disturbances[0].by.dy`, `safety.radius`. Two derived parameters exist:
//! `disturbances[i].size` (length of the `by` push, its direction kept) and
//! `disturbances[i].direction` (its angle from the x axis, rad, its length kept), and `n`
//! keeps the first n agents of the base (and the disturbances of those). The changed document
//! is parsed as a scenario again, so every value is range-checked as in a scenario file.

use std::fmt;

use toml::{Table, Value};

/// One step of a path.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Segment {
    /// A table key.
    Key(String),
    /// An array position (0-based).
    Index(usize),
    /// Every element of an array.
    All,
}

/// A parsed parameter path.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ParamPath {
    segments: Vec<Segment>,
}

impl fmt::Display for ParamPath {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, s) in self.segments.iter().enumerate() {
            match s {
                Segment::Key(k) if i == 0 => write!(f, "{k}")?,
                Segment::Key(k) => write!(f, ".{k}")?,
                Segment::Index(j) => write!(f, "[{j}]")?,
                Segment::All => write!(f, "[*]")?,
            }
        }
        Ok(())
    }
}

impl ParamPath {
    /// Parses `a.b[0].c` / `a[*].b`.
    pub fn parse(text: &str) -> Result<ParamPath, String> {
        let mut segments = Vec::new();
        for part in text.split('.') {
            let (key, mut rest) = match part.find('[') {
                Some(i) => (&part[..i], &part[i..]),
                None => (part, ""),
            };
            if key.is_empty()
                || !key
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
            {
                return Err(format!(
                    "{text:?}: {part:?} is not a key (letters, digits, _)"
                ));
            }
            segments.push(Segment::Key(key.to_owned()));
            while !rest.is_empty() {
                let close = rest
                    .find(']')
                    .filter(|_| rest.starts_with('['))
                    .ok_or_else(|| format!("{text:?}: unbalanced [ ] in {part:?}"))?;
                let inner = &rest[1..close];
                segments.push(if inner == "*" {
                    Segment::All
                } else {
                    Segment::Index(
                        inner.parse().map_err(|_| {
                            format!("{text:?}: [{inner}] is neither an index nor [*]")
                        })?,
                    )
                });
                rest = &rest[close + 1..];
            }
        }
        Ok(ParamPath { segments })
    }

    /// Sets the number `x` at this path in `doc` (a scenario file's top table).
    pub fn set_number(&self, doc: &mut Table, x: f64) -> Result<(), String> {
        match self.segments.as_slice() {
            [Segment::Key(k)] if k == "n" => keep_agents(doc, x),
            [prefix @ .., Segment::Key(k)]
                if (k == "size" || k == "direction")
                    && matches!(prefix.first(), Some(Segment::Key(d)) if d == "disturbances") =>
            {
                let by_size = k == "size";
                for_each(doc, prefix, &mut |v, at| push_polar(v, at, by_size, x))
            }
            _ => self.set_value(doc, number(x), false),
        }
    }

    /// Sets `value` at this path in `doc`; a table is merged into an existing table.
    pub fn set_value(&self, doc: &mut Table, value: Value, merge: bool) -> Result<(), String> {
        let (last, prefix) = match self.segments.split_last() {
            Some((Segment::Key(k), p)) => (k.clone(), p),
            _ => return Err(format!("{self}: must end in a key")),
        };
        for_each(doc, prefix, &mut |v, at| {
            let Value::Table(t) = v else {
                return Err(format!("{at} is not a table"));
            };
            let value = value.clone();
            match (t.get_mut(&last), value) {
                (Some(Value::Table(old)), Value::Table(new)) if merge => {
                    merge_tables(old, new);
                }
                // An integral number keeps an integer slot an integer (ids, agent numbers).
                (Some(old @ Value::Integer(_)), Value::Float(f))
                    if f.fract() == 0.0 && f.abs() < 9e15 =>
                {
                    *old = Value::Integer(f as i64);
                }
                (_, value) => {
                    t.insert(last.clone(), value);
                }
            }
            Ok(())
        })
    }
}

fn number(x: f64) -> Value {
    Value::Float(x)
}

fn merge_tables(old: &mut Table, new: Table) {
    for (k, v) in new {
        match (old.get_mut(&k), v) {
            (Some(Value::Table(o)), Value::Table(n)) => merge_tables(o, n),
            (_, v) => {
                old.insert(k, v);
            }
        }
    }
}

/// Calls `f` on every value `prefix` selects (all elements for `[*]`), with its path.
fn for_each(
    doc: &mut Table,
    prefix: &[Segment],
    f: &mut dyn FnMut(&mut Value, &str) -> Result<(), String>,
) -> Result<(), String> {
    let mut root = Value::Table(std::mem::take(doc));
    let r = walk(&mut root, prefix, String::new(), f);
    if let Value::Table(t) = root {
        *doc = t;
    }
    r
}

fn walk(
    v: &mut Value,
    rest: &[Segment],
    at: String,
    f: &mut dyn FnMut(&mut Value, &str) -> Result<(), String>,
) -> Result<(), String> {
    let Some((seg, rest)) = rest.split_first() else {
        return f(v, if at.is_empty() { "the scenario" } else { &at });
    };
    match seg {
        Segment::Key(k) => {
            let here = if at.is_empty() {
                k.clone()
            } else {
                format!("{at}.{k}")
            };
            match v {
                Value::Table(t) => match t.get_mut(k) {
                    Some(next) => walk(next, rest, here, f),
                    None => Err(format!("the scenario has no {here}")),
                },
                _ => Err(format!("{at} is not a table")),
            }
        }
        Segment::Index(i) => match v {
            Value::Array(a) => {
                let len = a.len();
                match a.get_mut(*i) {
                    Some(next) => walk(next, rest, format!("{at}[{i}]"), f),
                    None => Err(format!("the scenario has no {at}[{i}] ({len} entries)")),
                }
            }
            _ => Err(format!("{at} is not an array")),
        },
        Segment::All => match v {
            Value::Array(a) => {
                for (i, next) in a.iter_mut().enumerate() {
                    walk(next, rest, format!("{at}[{i}]"), f)?;
                }
                Ok(())
            }
            _ => Err(format!("{at} is not an array")),
        },
    }
}

fn float(v: Option<&Value>) -> Option<f64> {
    match v {
        Some(Value::Float(f)) => Some(*f),
        Some(Value::Integer(i)) => Some(*i as f64),
        _ => None,
    }
}

/// Sets the length (`by_size`) or the angle of a disturbance's `by` push, keeping the other.
fn push_polar(v: &mut Value, at: &str, by_size: bool, x: f64) -> Result<(), String> {
    let Some(Value::Table(by)) = v.as_table_mut().and_then(|t| t.get_mut("by")) else {
        return Err(format!(
            "{at} has no `by` push (size and direction apply to `by`)"
        ));
    };
    let (dx, dy) = (
        float(by.get("dx")).unwrap_or(0.0),
        float(by.get("dy")).unwrap_or(0.0),
    );
    let len = dx.hypot(dy);
    let (dx, dy) = if by_size {
        if len > 0.0 {
            // Scaling (not cos/sin of the angle) keeps an axis-aligned push exactly on its axis.
            (dx * (x / len), dy * (x / len))
        } else {
            (0.0, x)
        }
    } else {
        (len * x.cos(), len * x.sin())
    };
    by.insert("dx".into(), number(dx));
    by.insert("dy".into(), number(dy));
    Ok(())
}

/// Keeps agents 1..=n of the document and the disturbances of those agents.
fn keep_agents(doc: &mut Table, x: f64) -> Result<(), String> {
    let have = doc
        .get("agents")
        .and_then(Value::as_array)
        .map_or(0, Vec::len);
    if !(x.fract() == 0.0 && x >= 1.0 && x <= have as f64) {
        return Err(format!(
            "n = {x}: must be a whole number in 1..={have} (the base scenario's agents)"
        ));
    }
    let n = x as i64;
    let id = |v: &Value| v.get("id").and_then(Value::as_integer).unwrap_or(0);
    let agent = |v: &Value| v.get("agent").and_then(Value::as_integer).unwrap_or(0);
    if let Some(Value::Array(a)) = doc.get_mut("agents") {
        a.retain(|v| id(v) <= n);
    }
    if let Some(Value::Array(d)) = doc.get_mut("disturbances") {
        d.retain(|v| agent(v) <= n);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn doc() -> Table {
        toml::from_str(
            "h = 0.01\n[gains]\nl = 2.0\n[[agents]]\nid = 1\nreference = { a = 0.6 }\n\
             [[agents]]\nid = 2\nreference = { a = 0.6 }\n\
             [[disturbances]]\nagent = 2\nby = { dx = 0.0, dy = 0.15 }\n",
        )
        .expect("toml")
    }

    #[test]
    fn paths_parse_and_print_back() {
        for p in [
            "h",
            "gains.l",
            "agents[*].reference.a",
            "disturbances[0].by.dy",
        ] {
            assert_eq!(ParamPath::parse(p).expect(p).to_string(), p);
        }
        assert!(ParamPath::parse("gains..l").is_err());
        assert!(ParamPath::parse("agents[x].a").is_err());
        assert!(ParamPath::parse("agents[0.a").is_err());
    }

    #[test]
    fn numbers_land_where_the_path_says() {
        let mut d = doc();
        ParamPath::parse("gains.l")
            .unwrap()
            .set_number(&mut d, 4.0)
            .unwrap();
        ParamPath::parse("agents[*].reference.a")
            .unwrap()
            .set_number(&mut d, 0.9)
            .unwrap();
        assert_eq!(d["gains"]["l"].as_float(), Some(4.0));
        assert_eq!(d["agents"][1]["reference"]["a"].as_float(), Some(0.9));
        ParamPath::parse("disturbances[0].size")
            .unwrap()
            .set_number(&mut d, 0.5)
            .unwrap();
        assert_eq!(d["disturbances"][0]["by"]["dx"].as_float(), Some(0.0));
        assert_eq!(d["disturbances"][0]["by"]["dy"].as_float(), Some(0.5));
        ParamPath::parse("disturbances[0].direction")
            .unwrap()
            .set_number(&mut d, 0.0)
            .unwrap();
        assert_eq!(d["disturbances"][0]["by"]["dx"].as_float(), Some(0.5));
        let e = ParamPath::parse("limits.v_max")
            .unwrap()
            .set_number(&mut d, 1.0)
            .unwrap_err();
        assert!(e.contains("no limits"), "{e}");
        let e = ParamPath::parse("agents[5].id")
            .unwrap()
            .set_number(&mut d, 1.0);
        assert!(e.unwrap_err().contains("agents[5]"));
    }

    #[test]
    fn n_keeps_the_first_agents_and_their_disturbances() {
        let mut d = doc();
        ParamPath::parse("n")
            .unwrap()
            .set_number(&mut d, 1.0)
            .unwrap();
        assert_eq!(d["agents"].as_array().map(Vec::len), Some(1));
        assert_eq!(d["disturbances"].as_array().map(Vec::len), Some(0));
        let e = ParamPath::parse("n").unwrap().set_number(&mut doc(), 3.0);
        assert!(e.unwrap_err().contains("1..=2"));
    }
}
