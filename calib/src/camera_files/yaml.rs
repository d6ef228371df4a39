//! The small YAML subset that OpenCV `FileStorage`, ROS `camera_calibration_parsers` and
//! Kalibr (PyYAML) write: `%YAML` directives and `---`, `# comments`, nested block
//! mappings by indentation, scalars (plain or quoted), flow sequences `[a, b, …]` that may
//! span lines, block sequences of scalars (`- a`), sequences of sequences (a matrix's
//! rows: `[[a, b], [c, d]]`, `- [a, b]` or `- - a` / `  - b`), and tags such as
//! `!!opencv-matrix` (ignored). Enough to read camera files without a YAML dependency;
//! anything else is a syntax error.

use std::fmt::Write;

/// A parsed value.
#[derive(Clone, Debug, PartialEq)]
pub enum Value {
    Scalar(String),
    Sequence(Vec<String>),
    /// A sequence of sequences of scalars (a matrix's rows).
    Rows(Vec<Vec<String>>),
    Mapping(Mapping),
}

/// An ordered mapping; keys are unique.
pub type Mapping = Vec<(String, Value)>;

/// A syntax error, with the line it is on (from 1).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SyntaxError {
    pub line: usize,
    pub reason: String,
}

struct Line<'a> {
    number: usize,
    indent: usize,
    text: &'a str,
}

/// Removes a `#` comment that is not inside quotes.
fn strip_comment(s: &str) -> &str {
    let mut quote = None;
    for (k, ch) in s.char_indices() {
        match (ch, quote) {
            ('"' | '\'', None) => quote = Some(ch),
            (c, Some(q)) if c == q => quote = None,
            ('#', None) if k == 0 || s[..k].ends_with([' ', '\t']) => return &s[..k],
            _ => {}
        }
    }
    s
}

fn unquote(s: &str) -> String {
    let s = s.trim();
    for q in ['"', '\''] {
        if s.len() >= 2 && s.starts_with(q) && s.ends_with(q) {
            return s[1..s.len() - 1].to_string();
        }
    }
    s.to_string()
}

/// Parses a document into its top-level mapping.
pub fn parse(text: &str) -> Result<Mapping, SyntaxError> {
    let lines: Vec<Line> = text
        .lines()
        .enumerate()
        .filter_map(|(n, raw)| {
            let t = strip_comment(raw).trim_end();
            let body = t.trim_start();
            if body.is_empty() || body.starts_with('%') || body == "---" || body == "..." {
                return None;
            }
            Some(Line { number: n + 1, indent: t.len() - body.len(), text: body })
        })
        .collect();
    let mut pos = 0;
    let indent = lines.first().map_or(0, |l| l.indent);
    let map = mapping(&lines, &mut pos, indent)?;
    if let Some(l) = lines.get(pos) {
        return Err(SyntaxError { line: l.number, reason: "unexpected indentation".into() });
    }
    Ok(map)
}

fn mapping(lines: &[Line], pos: &mut usize, indent: usize) -> Result<Mapping, SyntaxError> {
    let mut out: Mapping = Vec::new();
    while let Some(line) = lines.get(*pos) {
        if line.indent < indent {
            break;
        }
        if line.indent > indent {
            return Err(SyntaxError { line: line.number, reason: "unexpected indentation".into() });
        }
        let err = |reason: &str| SyntaxError { line: line.number, reason: reason.into() };
        let (key, rest) = line.text.split_once(':').ok_or_else(|| err("expected `key: value`"))?;
        let key = unquote(key);
        if out.iter().any(|(k, _)| *k == key) {
            return Err(err(&format!("key `{key}` appears twice")));
        }
        let mut rest = rest.trim();
        if rest.starts_with("!!") {
            rest = rest.split_once(' ').map_or("", |(_, r)| r.trim());
        }
        *pos += 1;
        let value = if rest.starts_with('[') {
            flow_value(&flow_text(rest, lines, pos, line.number)?, line.number)?
        } else if !rest.is_empty() {
            Value::Scalar(unquote(rest))
        } else {
            match lines.get(*pos) {
                Some(next) if is_item(next.text) && next.indent >= indent => {
                    block_sequence(lines, pos, next.indent)?
                }
                Some(next) if next.indent > indent => Value::Mapping(mapping(lines, pos, next.indent)?),
                _ => Value::Scalar(String::new()),
            }
        };
        out.push((key, value));
    }
    Ok(out)
}

/// Whether a line is a block sequence item (`- x`, or a lone `-`).
fn is_item(text: &str) -> bool {
    text == "-" || text.starts_with("- ")
}

/// A flow sequence starting with `first`, continued over following lines (advancing
/// `pos`) until its brackets balance.
fn flow_text(first: &str, lines: &[Line], pos: &mut usize, number: usize) -> Result<String, SyntaxError> {
    let depth = |s: &str| s.matches('[').count() as i64 - s.matches(']').count() as i64;
    let mut flow = first.to_string();
    while depth(&flow) > 0 {
        let next = lines
            .get(*pos)
            .ok_or_else(|| SyntaxError { line: number, reason: "unterminated `[` sequence".into() })?;
        flow.push(' ');
        flow.push_str(next.text);
        *pos += 1;
    }
    Ok(flow)
}

/// `[a, b]` as a sequence, `[[a, b], [c, d]]` as rows.
fn flow_value(flow: &str, number: usize) -> Result<Value, SyntaxError> {
    let err = |reason: &str| SyntaxError { line: number, reason: reason.into() };
    let inner = flow
        .trim()
        .strip_prefix('[')
        .and_then(|s| s.strip_suffix(']'))
        .ok_or_else(|| err("expected `[ … ]`"))?;
    if inner.contains(['{', '}']) {
        return Err(err("flow mappings are not supported"));
    }
    let scalars = |s: &str| s.split(',').map(unquote).filter(|s| !s.is_empty()).collect::<Vec<_>>();
    if !inner.contains('[') {
        return Ok(Value::Sequence(scalars(inner)));
    }
    let mut rows = Vec::new();
    let mut rest = inner.trim();
    while !rest.is_empty() {
        let body = rest.strip_prefix('[').ok_or_else(|| err("a sequence mixes rows and scalars"))?;
        let (row, after) = body.split_once(']').ok_or_else(|| err("unterminated `[` row"))?;
        if row.contains('[') {
            return Err(err("sequences nested deeper than rows are not supported"));
        }
        rows.push(scalars(row));
        rest = after.trim_start().strip_prefix(',').unwrap_or(after).trim_start();
    }
    Ok(Value::Rows(rows))
}

/// A block sequence at `indent`: of scalars, or of rows (`- [a, b]` or `- - a`).
fn block_sequence(lines: &[Line], pos: &mut usize, indent: usize) -> Result<Value, SyntaxError> {
    let mut scalars = Vec::new();
    let mut rows = Vec::new();
    while let Some(l) = lines.get(*pos).filter(|l| l.indent == indent && is_item(l.text)) {
        *pos += 1;
        let item = l.text[1..].trim_start();
        if item.starts_with('[') {
            match flow_value(&flow_text(item, lines, pos, l.number)?, l.number)? {
                Value::Sequence(row) => rows.push(row),
                _ => {
                    return Err(SyntaxError {
                        line: l.number,
                        reason: "sequences nested deeper than rows are not supported".into(),
                    })
                }
            }
        } else if is_item(item) {
            let inner = indent + (l.text.len() - item.len());
            let mut row = vec![unquote(&item[1..])];
            while let Some(m) = lines.get(*pos).filter(|m| m.indent == inner && is_item(m.text)) {
                row.push(unquote(&m.text[1..]));
                *pos += 1;
            }
            rows.push(row);
        } else {
            scalars.push(unquote(item));
        }
        if !scalars.is_empty() && !rows.is_empty() {
            return Err(SyntaxError { line: l.number, reason: "a sequence mixes rows and scalars".into() });
        }
    }
    Ok(if rows.is_empty() { Value::Sequence(scalars) } else { Value::Rows(rows) })
}

/// Formats a number so it reads back bit-exactly and is typed as a real in YAML (`520.`
/// rather than `520`, as OpenCV writes it).
pub fn real(x: f64) -> String {
    let mut s = format!("{x}");
    if !s.contains(['.', 'e', 'E', 'N', 'i']) {
        s.push('.');
    }
    s
}

/// `[a, b, …]` of reals.
pub fn flow(values: &[f64]) -> String {
    let mut s = String::from("[ ");
    for (k, v) in values.iter().enumerate() {
        let _ = write!(s, "{}{}", if k > 0 { ", " } else { "" }, real(*v));
    }
    s.push_str(" ]");
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_opencv_and_ros_constructs() {
        let text = "%YAML:1.0\n---\nimage_width: 640 # px\nname: \"left # cam\"\nK: !!opencv-matrix\n   rows: 3\n   dt: d\n   data: [ 1., 2.,\n       3. ]\nD:\n  - 0.5\n  - -1e-3\n";
        let m = parse(text).unwrap();
        assert_eq!(m[0], ("image_width".into(), Value::Scalar("640".into())));
        assert_eq!(m[1], ("name".into(), Value::Scalar("left # cam".into())));
        let Value::Mapping(k) = &m[2].1 else { panic!("{:?}", m[2]) };
        assert_eq!(k[2].1, Value::Sequence(vec!["1.".into(), "2.".into(), "3.".into()]));
        assert_eq!(m[3].1, Value::Sequence(vec!["0.5".into(), "-1e-3".into()]));
    }

    #[test]
    fn parses_the_three_ways_pyyaml_writes_a_matrix() {
        let rows = Value::Rows(vec![vec!["1.0".into(), "2".into()], vec!["3".into(), "-4e-5".into()]]);
        let texts = [
            "cam1:\n  T: [[1.0, 2], [3,\n    -4e-5]]\n  x: 1\n",
            "cam1:\n  T:\n  - [1.0, 2]\n  - [3, -4e-5]\n  x: 1\n",
            "cam1:\n  T:\n    - - 1.0\n      - 2\n    - - 3\n      - -4e-5\n  x: 1\n",
        ];
        for text in texts {
            let m = parse(text).unwrap();
            let Value::Mapping(cam) = &m[0].1 else { panic!("{m:?}") };
            assert_eq!(cam[0].1, rows, "{text}");
            assert_eq!(cam[1].1, Value::Scalar("1".into()), "{text}");
        }
        assert_eq!(parse("a: []\n").unwrap()[0].1, Value::Sequence(vec![]));
        assert!(parse("a:\n- 1\n- [2]\n").unwrap_err().reason.contains("mixes"));
    }

    #[test]
    fn syntax_errors_name_the_line() {
        assert_eq!(parse("a: 1\n  b: 2\n").unwrap_err().line, 2);
        assert_eq!(parse("a: 1\na: 2\n").unwrap_err().reason, "key `a` appears twice");
        assert_eq!(parse("a: 1\njunk\n").unwrap_err().line, 2);
        assert!(parse("a: [1, 2\n").unwrap_err().reason.contains("unterminated"));
    }

    #[test]
    fn reals_round_trip_and_look_real() {
        for x in [520.0, 0.0, -0.1 + 0.3, 1e-300, 6.02e23] {
            let s = real(x);
            assert_eq!(s.parse::<f64>().unwrap(), x);
            assert!(s.contains(['.', 'e']), "{s}");
        }
    }
}
