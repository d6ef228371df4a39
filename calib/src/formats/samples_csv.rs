//! The samples CSV (`docs/formats.md`): header row; `tag` (`home`, `arcJ`, `random`),
//! `q1`..`qN` motor readings (rad), optional `x,y,z` (mm), optional `u1,v1,u2,v2,…` (px;
//! empty = not seen), optional `approach1`..`approachN` (−1, 0, 1: the way each reading last
//! moved before the sample, for a fit of backlash). Other columns are ignored. Fields are plain (no quoting).

use crate::samples::{Sample, Tag};
use nalgebra::{Point2, Vector3};
use std::fmt::Write;

/// A problem at a place in the file. Lines are 1-based and count the header.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("line {line}{}: {reason}", column.as_ref().map(|c| format!(", column `{c}`")).unwrap_or_default())]
pub struct CsvError {
    pub line: usize,
    pub column: Option<String>,
    pub reason: String,
}

fn err(line: usize, column: Option<&str>, reason: impl Into<String>) -> CsvError {
    CsvError { line, column: column.map(str::to_string), reason: reason.into() }
}

/// Parsed file: the samples and the number of cameras it has pixel columns for.
#[derive(Clone, Debug, PartialEq)]
pub struct SamplesFile {
    pub joints: usize,
    pub cameras: usize,
    pub samples: Vec<Sample>,
    /// 1-based file line of each sample, for messages about it.
    pub lines: Vec<usize>,
}

struct Layout {
    tag: usize,
    q: Vec<usize>,
    xyz: Option<[usize; 3]>,
    uv: Vec<[usize; 2]>,
    approach: Vec<usize>,
}

fn layout(header: &[&str]) -> Result<Layout, CsvError> {
    let find = |name: &str| header.iter().position(|h| *h == name);
    let tag = find("tag").ok_or_else(|| err(1, None, "no `tag` column"))?;
    let q: Vec<usize> = (1..).map_while(|j| find(&format!("q{j}"))).collect();
    if q.is_empty() {
        return Err(err(1, None, "no joint columns: expected q1, q2, …"));
    }
    if let Some(extra) = header
        .iter()
        .find(|h| h.strip_prefix('q').and_then(|n| n.parse::<usize>().ok()).is_some_and(|n| n > q.len()))
    {
        return Err(err(
            1,
            Some(extra),
            format!("joint columns must run q1..qN without gaps; q{} is missing", q.len() + 1),
        ));
    }
    let xyz = match (find("x"), find("y"), find("z")) {
        (Some(x), Some(y), Some(z)) => Some([x, y, z]),
        (None, None, None) => None,
        _ => return Err(err(1, None, "x, y and z must all be present or all absent")),
    };
    let mut uv = Vec::new();
    for c in 1.. {
        match (find(&format!("u{c}")), find(&format!("v{c}"))) {
            (Some(u), Some(v)) => uv.push([u, v]),
            (None, None) => break,
            _ => return Err(err(1, None, format!("camera {c} needs both u{c} and v{c}"))),
        }
    }
    // One approach per joint or none: a fit that knew the sides of some joints only would
    // take the others as never reversing.
    let approach: Vec<usize> = (1..).map_while(|j| find(&format!("approach{j}"))).collect();
    if let Some(odd) = header.iter().find(|h| {
        h.strip_prefix("approach")
            .and_then(|n| n.parse::<usize>().ok())
            .is_some_and(|n| n == 0 || n > approach.len())
    }) {
        return Err(err(1, Some(odd), "approach columns must run approach1..approachN without gaps"));
    }
    if !approach.is_empty() && approach.len() != q.len() {
        return Err(err(
            1,
            None,
            format!("{} approach columns for {} joints: give one per joint or none", approach.len(), q.len()),
        ));
    }
    let mut seen = std::collections::HashSet::new();
    if let Some(dup) = header.iter().find(|h| !h.is_empty() && !seen.insert(**h)) {
        return Err(err(1, Some(dup), "duplicate column"));
    }
    Ok(Layout { tag, q, xyz, uv, approach })
}

/// Largest magnitude of a joint reading (rad, motor units): 1e4 rad is 1600 turns, beyond
/// any encoder a calibration could use. Finite but absurd values (`1e308`) overflow the
/// estimation's squares to infinity and gave models that could not be read back.
const MAX_READING_RAD: f64 = 1e4;
/// Largest magnitude of a tracker coordinate (mm): a kilometre.
const MAX_POINT_MM: f64 = 1e6;
/// Largest magnitude of a pixel coordinate: far outside any image, yet squares stay finite.
const MAX_PIXEL: f64 = 1e6;

fn number(line: usize, column: &str, cell: &str, bound: f64) -> Result<f64, CsvError> {
    let v: f64 =
        cell.trim().parse().map_err(|_| err(line, Some(column), format!("not a number: `{cell}`")))?;
    if !v.is_finite() {
        return Err(err(line, Some(column), format!("not a finite number: `{cell}`")));
    }
    if v.abs() > bound {
        return Err(err(line, Some(column), format!("`{cell}` is outside ±{bound:e}")));
    }
    Ok(v)
}

/// Parses a samples file.
pub fn parse(text: &str) -> Result<SamplesFile, CsvError> {
    // A UTF-8 byte-order mark (spreadsheet exports) is not part of the first column's name.
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut lines = text.lines().enumerate().map(|(i, l)| (i + 1, l.trim_end_matches('\r')));
    let (_, header_line) = lines.next().ok_or_else(|| err(1, None, "empty file: expected a header row"))?;
    let header: Vec<&str> = header_line.split(',').map(str::trim).collect();
    let lay = layout(&header)?;
    let joints = lay.q.len();
    let mut samples = Vec::new();
    let mut numbers = Vec::new();
    for (line, text) in lines {
        if text.trim().is_empty() {
            continue;
        }
        if text.contains('"') {
            return Err(err(line, None, "quoted fields are not supported"));
        }
        let cells: Vec<&str> = text.split(',').map(str::trim).collect();
        if cells.len() != header.len() {
            return Err(err(line, None, format!("{} fields, the header has {}", cells.len(), header.len())));
        }
        let tag = match cells[lay.tag] {
            "home" => Tag::Home,
            "random" => Tag::Random,
            t => match t.strip_prefix("arc").and_then(|j| j.parse::<usize>().ok()) {
                Some(j) if (1..=joints).contains(&j) => Tag::Arc(j - 1),
                Some(j) if j > joints => {
                    return Err(err(
                        line,
                        Some("tag"),
                        format!("`{t}` moves joint {j}, but the header has readings for {joints} joints (q1..q{joints}): is a q{j} column missing?"),
                    ))
                }
                _ => {
                    return Err(err(
                        line,
                        Some("tag"),
                        format!("`{t}` is not home, random or arcJ with J in 1..={joints}"),
                    ))
                }
            },
        };
        let q = lay
            .q
            .iter()
            .map(|&c| number(line, header[c], cells[c], MAX_READING_RAD))
            .collect::<Result<Vec<f64>, _>>()?;
        let point = match lay.xyz {
            Some(cols) if cols.iter().all(|&c| cells[c].is_empty()) => None,
            Some(cols) => {
                let v = cols.map(|c| number(line, header[c], cells[c], MAX_POINT_MM));
                Some(Vector3::new(v[0].clone()?, v[1].clone()?, v[2].clone()?))
            }
            None => None,
        };
        let mut pixels = Vec::with_capacity(lay.uv.len());
        for [u, v] in &lay.uv {
            pixels.push(match (cells[*u].is_empty(), cells[*v].is_empty()) {
                (true, true) => None,
                (false, false) => Some(Point2::new(
                    number(line, header[*u], cells[*u], MAX_PIXEL)?,
                    number(line, header[*v], cells[*v], MAX_PIXEL)?,
                )),
                _ => return Err(err(line, Some(header[*u]), "a pixel needs both u and v (or neither)")),
            });
        }
        let approach = lay
            .approach
            .iter()
            .map(|&c| match cells[c] {
                "1" | "+1" => Ok(1),
                "0" => Ok(0),
                "-1" => Ok(-1),
                other => Err(err(line, Some(header[c]), format!("`{other}` is not -1, 0 or 1"))),
            })
            .collect::<Result<Vec<i8>, _>>()?;
        samples.push(Sample { tag, q, point, pixels, approach, pixel_sigma: Vec::new() });
        numbers.push(line);
    }
    Ok(SamplesFile { joints, cameras: lay.uv.len(), samples, lines: numbers })
}

fn tag_name(tag: Tag) -> String {
    match tag {
        Tag::Home => "home".into(),
        Tag::Random => "random".into(),
        Tag::Arc(j) => format!("arc{}", j + 1),
    }
}

/// Writes samples in the same format (x,y,z only if any sample has a point, the approach
/// only if any sample has one; a sample without is written as 0, unknown).
pub fn write(samples: &[Sample], joints: usize, cameras: usize) -> String {
    let with_xyz = samples.iter().any(|s| s.point.is_some());
    let with_approach = samples.iter().any(|s| !s.approach.is_empty());
    let mut out = String::from("tag");
    (1..=joints).for_each(|j| write!(out, ",q{j}").unwrap());
    if with_xyz {
        out.push_str(",x,y,z");
    }
    (1..=cameras).for_each(|c| write!(out, ",u{c},v{c}").unwrap());
    if with_approach {
        (1..=joints).for_each(|j| write!(out, ",approach{j}").unwrap());
    }
    out.push('\n');
    for s in samples {
        out.push_str(&tag_name(s.tag));
        s.q.iter().for_each(|q| write!(out, ",{q:.17e}").unwrap());
        if with_xyz {
            match s.point {
                Some(p) => write!(out, ",{:.17e},{:.17e},{:.17e}", p.x, p.y, p.z).unwrap(),
                None => out.push_str(",,,"),
            }
        }
        for c in 0..cameras {
            match s.pixels.get(c).copied().flatten() {
                Some(p) => write!(out, ",{:.17e},{:.17e}", p.x, p.y).unwrap(),
                None => out.push_str(",,"),
            }
        }
        if with_approach {
            (0..joints).for_each(|j| write!(out, ",{}", s.approach.get(j).copied().unwrap_or(0)).unwrap());
        }
        out.push('\n');
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finite_but_absurd_values_are_refused_naming_line_and_column() {
        let head = "tag,q1,q2,x,y,z,u1,v1\n";
        for (row, column) in [
            ("home,1e308,0,1,2,3,4,5", "q1"),
            ("home,0,-2e4,1,2,3,4,5", "q2"),
            ("home,0,0,1,1e308,3,4,5", "y"),
            ("home,0,0,1,2,3,4,-1e308", "v1"),
        ] {
            let e = parse(&format!("{head}home,0,0,1,2,3,4,5\n{row}\n")).unwrap_err();
            assert_eq!((e.line, e.column.as_deref()), (3, Some(column)), "{e}");
            assert!(e.reason.contains("is outside ±"), "{e}");
        }
        assert!(
            parse(&format!("{head}home,1e4,-1e4,-1e6,0,1e6,1e6,-1e6\n")).is_ok(),
            "the bounds are inclusive"
        );
    }

    #[test]
    fn a_byte_order_mark_is_not_part_of_the_first_column() {
        let f = parse("\u{feff}tag,q1\nhome,0.5\n").unwrap();
        assert_eq!(f.samples[0].q, vec![0.5]);
    }

    #[test]
    fn round_trip_is_exact() {
        let samples = vec![
            Sample {
                tag: Tag::Home,
                q: vec![0.1, -0.2],
                point: Some(Vector3::new(1.0, 2.0, 3.5)),
                pixels: vec![Some(Point2::new(10.25, 20.5)), None],
                approach: Vec::new(),
                pixel_sigma: Vec::new(),
            },
            Sample {
                tag: Tag::Arc(1),
                q: vec![0.1, 0.7],
                point: None,
                pixels: vec![None, Some(Point2::new(1.0 / 3.0, 2.0))],
                approach: Vec::new(),
                pixel_sigma: Vec::new(),
            },
        ];
        let back = parse(&write(&samples, 2, 2)).unwrap();
        assert_eq!(back.samples, samples);
        assert_eq!((back.joints, back.cameras, back.lines.clone()), (2, 2, vec![2, 3]));
        let sided: Vec<Sample> = samples
            .iter()
            .zip([vec![1, -1], vec![0, 1]])
            .map(|(s, a)| Sample { approach: a, ..s.clone() })
            .collect();
        let text = write(&sided, 2, 2);
        assert!(text.starts_with("tag,q1,q2,x,y,z,u1,v1,u2,v2,approach1,approach2\n"), "{text}");
        assert_eq!(parse(&text).unwrap().samples, sided);
    }

    #[test]
    fn extra_columns_are_ignored_and_order_is_free() {
        let f = parse("note,q2,tag,q1,x,y,z\nhello,0.5,random,0.25,1,2,3\n").unwrap();
        assert_eq!(f.samples[0].q, vec![0.25, 0.5]);
        assert_eq!(f.samples[0].point, Some(Vector3::new(1.0, 2.0, 3.0)));
    }

    #[test]
    fn every_bad_input_names_its_place() {
        let cases = [
            ("", 1, None, "empty"),
            ("q1\n", 1, None, "tag"),
            ("tag,x\n", 1, None, "joint columns"),
            ("tag,q1,q3\n", 1, Some("q3"), "gaps"),
            ("tag,q1,x,y\n", 1, None, "x, y and z"),
            ("tag,q1,u1\n", 1, None, "u1 and v1"),
            ("tag,q1,q1\n", 1, Some("q1"), "duplicate"),
            ("tag,q1\nhome,abc\n", 2, Some("q1"), "not a number"),
            ("tag,q1\nhome,NaN\n", 2, Some("q1"), "finite"),
            ("tag,q1\nhome\n", 2, None, "fields"),
            ("tag,q1\narc0,0\n", 2, Some("tag"), "arcJ"),
            ("tag,q1,q2,q3\narc4,0,0,0\n", 2, Some("tag"), "is a q4 column missing"),
            ("tag,q1,u1,v1\nhome,0,5,\n", 2, Some("u1"), "both u and v"),
            ("tag,q1,u1,v1\nhome,0,5,inf\n", 2, Some("v1"), "finite"),
            ("tag,q1,x,y,z\nhome,0,1,,3\n", 2, Some("y"), "not a number"),
            ("tag,q1\n\"home\",0\n", 2, None, "quoted"),
            ("tag,q1,q2,approach1\n", 1, None, "1 approach columns for 2 joints"),
            ("tag,q1,approach2\n", 1, Some("approach2"), "without gaps"),
            ("tag,q1,approach1\nhome,0,2\n", 2, Some("approach1"), "not -1, 0 or 1"),
            ("tag,q1,approach1\nhome,0,\n", 2, Some("approach1"), "not -1, 0 or 1"),
        ];
        for (text, line, column, reason) in cases {
            let e = parse(text).expect_err(text);
            assert_eq!(e.line, line, "{text:?}: {e}");
            assert_eq!(e.column.as_deref(), column, "{text:?}: {e}");
            assert!(e.to_string().contains(reason), "{text:?}: `{e}` should mention `{reason}`");
        }
    }
}
