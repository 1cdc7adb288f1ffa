//! Where things are in a scenario file: field paths, byte spans and line:column.
//!
//! The typed deserialisation cannot keep spans for every leaf (the internally tagged
//! reference enums buffer their content, which drops `Spanned`), so the file is parsed a
//! second time into a shape-agnostic tree of spans. Errors found on typed values are then
//! located by their field path, and toml's own errors (which carry only a byte span) are
//! named by the deepest field whose span contains theirs.

use std::fmt;
use std::ops::Range;

use serde::de::{self, Deserialize, Deserializer, IgnoredAny, MapAccess, SeqAccess, Visitor};
use toml::Spanned;

/// One step of a [`FieldPath`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Seg {
    /// A table key.
    Key(String),
    /// A 0-based position in an array (the file's order, not the agent id).
    Index(usize),
}

/// A field path such as `agents[1].reference.period` (indices are 0-based file positions).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct FieldPath(pub Vec<Seg>);

impl FieldPath {
    /// The document root.
    pub fn root() -> Self {
        Self(Vec::new())
    }

    /// This path extended by a key.
    pub fn key(&self, k: &str) -> Self {
        let mut v = self.0.clone();
        v.push(Seg::Key(k.to_owned()));
        Self(v)
    }

    /// This path extended by an array index.
    pub fn index(&self, i: usize) -> Self {
        let mut v = self.0.clone();
        v.push(Seg::Index(i));
        Self(v)
    }
}

impl fmt::Display for FieldPath {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.0.is_empty() {
            return f.write_str("(top level)");
        }
        for (i, s) in self.0.iter().enumerate() {
            match s {
                Seg::Key(k) if i == 0 => write!(f, "{k}")?,
                Seg::Key(k) => write!(f, ".{k}")?,
                Seg::Index(j) => write!(f, "[{j}]")?,
            }
        }
        Ok(())
    }
}

/// 1-based (line, column) of byte `offset` in `text`; the column counts characters.
pub fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let mut offset = offset.min(text.len());
    while !text.is_char_boundary(offset) {
        offset -= 1;
    }
    let before = &text[..offset];
    let line = before.matches('\n').count() + 1;
    let line_start = before.rfind('\n').map_or(0, |p| p + 1);
    let col = text[line_start..offset].chars().count() + 1;
    (line, col)
}

#[derive(Debug)]
struct Node {
    span: Range<usize>,
    key_span: Range<usize>,
    kind: Kind,
}

#[derive(Debug)]
enum Kind {
    Table(Vec<(String, Node)>),
    Array(Vec<Node>),
    Leaf,
}

/// The spans of every key and value of a syntactically valid TOML document.
#[derive(Debug)]
pub struct SpanTree {
    root: Vec<(String, Node)>,
}

impl SpanTree {
    /// The tree of `text`, or `None` when it is not valid TOML.
    pub fn parse(text: &str) -> Option<Self> {
        toml::from_str::<Root>(text)
            .ok()
            .map(|r| Self { root: r.0 })
    }

    /// The span of the value at `path`; for a path that does not exist (a missing field),
    /// the span of its deepest existing ancestor.
    pub fn span_of(&self, path: &FieldPath) -> Option<Range<usize>> {
        let mut table = &self.root;
        let mut array: Option<&Vec<Node>> = None;
        let mut found: Option<&Node> = None;
        for seg in &path.0 {
            let next = match (seg, array) {
                (Seg::Key(k), None) => table.iter().find(|(name, _)| name == k).map(|(_, n)| n),
                (Seg::Index(i), Some(a)) => a.get(*i),
                _ => None,
            };
            let Some(node) = next else { break };
            found = Some(node);
            match &node.kind {
                Kind::Table(t) => {
                    table = t;
                    array = None;
                }
                Kind::Array(a) => array = Some(a),
                Kind::Leaf => {}
            }
        }
        found.map(|n| n.span.clone())
    }

    /// The deepest field whose key or value span contains byte `offset`.
    pub fn path_at(&self, offset: usize) -> FieldPath {
        let mut path = FieldPath::root();
        Self::descend_table(&self.root, offset, &mut path);
        path
    }

    fn descend_table(table: &[(String, Node)], offset: usize, path: &mut FieldPath) {
        // Smallest enclosing span wins: a `[table]` header's span can be wide.
        let hit = table
            .iter()
            .filter(|(_, n)| contains(&n.span, offset) || contains(&n.key_span, offset))
            .min_by_key(|(_, n)| n.span.len());
        if let Some((k, n)) = hit {
            path.0.push(Seg::Key(k.clone()));
            Self::descend_node(n, offset, path);
        }
    }

    fn descend_node(node: &Node, offset: usize, path: &mut FieldPath) {
        match &node.kind {
            Kind::Table(t) => Self::descend_table(t, offset, path),
            Kind::Array(a) => {
                if let Some((i, n)) = a
                    .iter()
                    .enumerate()
                    .find(|(_, n)| contains(&n.span, offset))
                {
                    path.0.push(Seg::Index(i));
                    Self::descend_node(n, offset, path);
                }
            }
            Kind::Leaf => {}
        }
    }
}

fn contains(r: &Range<usize>, offset: usize) -> bool {
    r.start <= offset && offset < r.end.max(r.start + 1)
}

struct Root(Vec<(String, Node)>);

impl<'de> Deserialize<'de> for Root {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        match d.deserialize_map(KindVisitor)? {
            Kind::Table(t) => Ok(Root(t)),
            _ => Err(de::Error::custom("document is not a table")),
        }
    }
}

struct SpannedKind(Kind);

impl<'de> Deserialize<'de> for SpannedKind {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_any(KindVisitor).map(SpannedKind)
    }
}

fn node(key_span: Range<usize>, v: Spanned<SpannedKind>) -> Node {
    let span = v.span();
    Node {
        span,
        key_span,
        kind: v.into_inner().0,
    }
}

struct KindVisitor;

macro_rules! leaf {
    ($($name:ident: $t:ty),*) => {
        $(fn $name<E: de::Error>(self, _: $t) -> Result<Kind, E> { Ok(Kind::Leaf) })*
    };
}

impl<'de> Visitor<'de> for KindVisitor {
    type Value = Kind;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("any TOML value")
    }

    leaf!(visit_bool: bool, visit_i64: i64, visit_u64: u64, visit_f64: f64, visit_str: &str);

    fn visit_unit<E: de::Error>(self) -> Result<Kind, E> {
        Ok(Kind::Leaf)
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Kind, A::Error> {
        let mut v = Vec::new();
        while let Some(e) = seq.next_element::<Spanned<SpannedKind>>()? {
            let span = e.span();
            v.push(node(span, e));
        }
        Ok(Kind::Array(v))
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Kind, A::Error> {
        let mut v = Vec::new();
        while let Some(k) = map.next_key::<Spanned<String>>()? {
            let key_span = k.span();
            let key = k.into_inner();
            if key.starts_with("$__") {
                // toml encodes datetimes as a private one-key map; nothing to locate inside.
                map.next_value::<IgnoredAny>()?;
                continue;
            }
            let value = map.next_value::<Spanned<SpannedKind>>()?;
            v.push((key, node(key_span, value)));
        }
        Ok(Kind::Table(v))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DOC: &str = "h = 1\n[limits]\nv_max = 2\n\n[[agents]]\nid = 1\nreference = { type = \"line\", speed = 3 }\n[[agents]]\nid = 2\n";

    #[test]
    fn a_value_is_found_by_its_path_and_its_line() {
        let t = SpanTree::parse(DOC).expect("valid");
        let p = FieldPath::root()
            .key("agents")
            .index(0)
            .key("reference")
            .key("speed");
        let span = t.span_of(&p).expect("present");
        assert_eq!(line_col(DOC, span.start), (7, 38));
        assert_eq!(t.path_at(span.start), p);
    }

    #[test]
    fn a_missing_field_is_located_at_its_parent() {
        let t = SpanTree::parse(DOC).expect("valid");
        let p = FieldPath::root().key("agents").index(1).key("reference");
        let span = t.span_of(&p).expect("parent present");
        assert_eq!(line_col(DOC, span.start).0, 8);
    }

    #[test]
    fn paths_print_like_field_accessors() {
        let p = FieldPath::root()
            .key("agents")
            .index(1)
            .key("reference")
            .key("period");
        assert_eq!(p.to_string(), "agents[1].reference.period");
    }
}
