//! `docs/io.md` as a checked contract: its payload table (C name, iceoryx2 type name, size,
//! every field's offset and type), its code table (every code enum's values, the model flag
//! bits) and every format version it states are compared with shm-types, so the page
//! cannot drift from the wire. `mismatches` lists every disagreement; the mutation tests
//! show that a change in one place only is caught.

use super::{layouts, Layout};
use shm_types::*;
use std::collections::BTreeMap;

fn doc_path() -> std::path::PathBuf {
    std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../docs/io.md")
}

/// The cells of the markdown table rows whose first cell satisfies `first`.
fn rows<'a>(doc: &'a str, first: impl Fn(&str) -> bool + 'a) -> impl Iterator<Item = Vec<&'a str>> + 'a {
    doc.lines().filter(|l| l.starts_with('|')).filter_map(move |l| {
        let cells: Vec<&str> = l.trim_matches('|').split('|').map(str::trim).collect();
        first(cells[0]).then_some(cells)
    })
}

fn unquote(cell: &str) -> &str {
    cell.trim().trim_matches('`')
}

/// A Rust type name as the doc writes a field: `[shm_types::model::JointParams; 16]` →
/// (`[16]`, `JointParams`).
fn doc_form(rust_type: &str) -> (String, String) {
    let short = |t: &str| t.rsplit("::").next().unwrap().to_string();
    match rust_type.strip_prefix('[').and_then(|t| t.strip_suffix(']')) {
        Some(inner) => {
            let (elem, n) = inner.rsplit_once("; ").expect("array type");
            (format!("[{n}]"), short(elem))
        }
        None => (String::new(), short(rust_type)),
    }
}

/// `CamelCase` → `SCREAMING_SNAKE`, the doc's spelling of a code.
fn screaming(name: &str) -> String {
    let mut out = String::new();
    for (i, c) in name.chars().enumerate() {
        if c.is_uppercase() && i > 0 {
            out.push('_');
        }
        out.push(c.to_ascii_uppercase());
    }
    out
}

macro_rules! codes {
    ($t:ty) => {
        (0..256u32)
            .filter_map(|c| <$t>::from_code(c).map(|v| (c, screaming(&format!("{v:?}")))))
            .collect::<Vec<_>>()
    };
}

/// Every code table the doc must have: name → `(code, SCREAMING_NAME)`, from the enums
/// themselves (`from_code` over all small codes), and the model flags as bit numbers.
fn code_tables() -> BTreeMap<&'static str, Vec<(u32, String)>> {
    let flags = [
        (model_flags::FITTED, "FITTED"),
        (model_flags::CAMERAS_REFINED, "CAMERAS_REFINED"),
        (model_flags::DRIFT_SUSPECTED, "DRIFT_SUSPECTED"),
        (model_flags::EXTENDED, "EXTENDED"),
    ];
    BTreeMap::from([
        ("PredictionStatus", codes!(PredictionStatus)),
        ("DaemonState", codes!(DaemonState)),
        ("CommandKind", codes!(CommandKind)),
        ("CommandStatus", codes!(CommandStatus)),
        ("NextPose", codes!(NextPose)),
        ("ToolStatus", codes!(ToolStatus)),
        ("model_flags (bits)", flags.iter().map(|(bit, n)| (bit.trailing_zeros(), n.to_string())).collect()),
    ])
}

/// Every format version the page states: the number after "format version" (any case) or
/// after `` `format_version` `` followed by `≠`, `=` or "(currently".
fn stated_versions(doc: &str) -> Vec<(usize, u32)> {
    let mut out = Vec::new();
    for (k, line) in doc.lines().enumerate() {
        let lower = line.to_lowercase();
        for key in ["format version", "format_version`"] {
            for (at, _) in lower.match_indices(key) {
                let rest = lower[at + key.len()..].trim_start();
                let rest = ["≠", "=", "(currently", "is"]
                    .iter()
                    .find_map(|p| rest.strip_prefix(p))
                    .map_or(rest, str::trim_start);
                let digits: String = rest.chars().take_while(|c| c.is_ascii_digit()).collect();
                if let Ok(v) = digits.parse() {
                    out.push((k + 1, v));
                }
            }
        }
    }
    out
}

/// Parses one payload row's field list: `name@offset type` or `name[N]@offset type`.
fn doc_fields(cell: &str) -> Result<Vec<(String, usize, String)>, String> {
    cell.split(", ")
        .map(|f| {
            let (name, rest) = f.split_once('@').ok_or(format!("`{f}`: no @offset"))?;
            let (offset, ty) = rest.split_once(' ').ok_or(format!("`{f}`: no type after the offset"))?;
            let offset = offset.parse().map_err(|_| format!("`{f}`: offset `{offset}` is not a number"))?;
            let (base, array) = match name.split_once('[') {
                Some((b, n)) => (b, format!("[{n}")),
                None => (name, String::new()),
            };
            Ok((base.to_string(), offset, format!("{array} {ty}")))
        })
        .collect()
}

/// Every disagreement between `doc` and shm-types (empty when the page is true).
fn mismatches(doc: &str, layouts: &[Layout]) -> Vec<String> {
    let mut bad = Vec::new();
    let table: BTreeMap<&str, Vec<&str>> =
        rows(doc, |c| c.starts_with("`ecoself_")).map(|cells| (unquote(cells[0]), cells)).collect();
    for l in layouts {
        let Some(cells) = table.get(l.c_name) else {
            bad.push(format!("{}: no row in the payload table", l.c_name));
            continue;
        };
        if cells.len() != 4 {
            bad.push(format!("{}: expected 4 cells, found {}", l.c_name, cells.len()));
            continue;
        }
        if unquote(cells[1]) != l.type_name {
            bad.push(format!("{}: type name `{}`, code says `{}`", l.c_name, unquote(cells[1]), l.type_name));
        }
        if cells[2].parse::<usize>().ok() != Some(l.size) {
            bad.push(format!("{}: {} bytes, code says {}", l.c_name, cells[2], l.size));
        }
        let fields = match doc_fields(cells[3]) {
            Ok(f) => f,
            Err(e) => {
                bad.push(format!("{}: {e}", l.c_name));
                continue;
            }
        };
        let code: Vec<(String, usize, String)> = l
            .fields
            .iter()
            .map(|(name, offset, ty)| {
                let (array, elem) = doc_form(ty);
                (name.to_string(), *offset, format!("{array} {elem}"))
            })
            .collect();
        let show = |f: &(String, usize, String)| {
            let (array, ty) = f.2.split_once(' ').unwrap();
            format!("{}{array}@{} {ty}", f.0, f.1)
        };
        if fields != code {
            let doc_side: Vec<String> = fields.iter().map(show).collect();
            let code_side: Vec<String> = code.iter().map(show).collect();
            bad.push(format!(
                "{}: fields differ:\n  doc:  {}\n  code: {}",
                l.c_name,
                doc_side.join(", "),
                code_side.join(", ")
            ));
        }
    }
    for name in table.keys() {
        if !layouts.iter().any(|l| l.c_name == *name) {
            bad.push(format!("{name}: in the payload table but not a payload of shm-types"));
        }
    }
    let tables = code_tables();
    let key = |cell: &str| tables.keys().find(|k| cell.replace('`', "") == **k).copied();
    let documented: BTreeMap<&str, Vec<&str>> =
        rows(doc, |c| key(c).is_some()).map(|cells| (key(cells[0]).unwrap(), cells)).collect();
    for (name, values) in &tables {
        let Some(cells) = documented.get(name) else {
            bad.push(format!("codes `{name}`: no row in the code table"));
            continue;
        };
        let doc_values: Vec<(Option<u32>, String)> = cells[2]
            .split(", ")
            .map(|v| {
                let (n, label) = v.split_once(' ').unwrap_or((v, ""));
                (n.parse().ok(), label.to_string())
            })
            .collect();
        let code_values: Vec<(Option<u32>, String)> =
            values.iter().map(|(c, n)| (Some(*c), n.clone())).collect();
        if doc_values != code_values {
            bad.push(format!("codes `{name}`: doc says {}, code has {code_values:?}", cells[2]));
        }
        // The field carrying the codes exists in its payload's row.
        let field = unquote(cells[1]);
        let known = field.split_once('.').is_some_and(|(ty, f)| {
            layouts
                .iter()
                .any(|l| l.type_name == format!("ecoself::{ty}") && l.fields.iter().any(|x| x.0 == f))
        });
        if !known {
            bad.push(format!("codes `{name}`: field `{field}` is not a payload field"));
        }
    }
    let versions = stated_versions(doc);
    if versions.is_empty() {
        bad.push("no format version stated".into());
    }
    for (line, v) in versions {
        if v != FORMAT_VERSION {
            bad.push(format!("line {line}: format version {v}, FORMAT_VERSION is {FORMAT_VERSION}"));
        }
    }
    bad
}

fn io_md() -> String {
    std::fs::read_to_string(doc_path()).expect("docs/io.md")
}

#[test]
fn docs_io_md_matches_shm_types() {
    let bad = mismatches(&io_md(), &layouts());
    assert!(bad.is_empty(), "docs/io.md disagrees with shm-types:\n{}", bad.join("\n"));
}

/// Each edit of the page alone must be reported, naming what changed.
#[test]
fn a_change_in_the_doc_only_is_caught() {
    let doc = io_md();
    let cases = [
        ("camera_id@4 u32", "camera_id@8 u32", "ecoself_camera_detections: fields differ"),
        ("last_residuals@160 FitStats", "last_residuals@160 f64", "ecoself_daemon_status: fields differ"),
        ("| 2080 |", "| 2088 |", "ecoself_camera_detections: 2088 bytes"),
        (", k2@56 f64", "", "ecoself_camera_params: fields differ"),
        ("this is format version 5", "this is format version 1", "format version 1, FORMAT_VERSION is"),
        ("`format_version` ≠ 5", "`format_version` ≠ 1", "format version 1, FORMAT_VERSION is"),
        ("4 WRONG_FORMAT_VERSION |", "5 WRONG_FORMAT_VERSION |", "codes `PredictionStatus`"),
        ("2 DRIFT_SUSPECTED", "3 DRIFT_SUSPECTED", "codes `model_flags (bits)`"),
        ("tool_mass_kg@24 f64", "tool_mass_kg@20 f64", "ecoself_tool_request: fields differ"),
        ("3 INVALID_MASS, 4", "4 INVALID_MASS, 4", "codes `ToolStatus`"),
        ("`ecoself::Marker`", "`ecoself::Mark`", "ecoself_marker: type name `ecoself::Mark`"),
        (
            "| `NextPose` | `CalibrationNeeds.next_kind`",
            "| `NextPose` | `CalibrationNeeds.next_pose`",
            "not a payload field",
        ),
    ];
    for (from, to, needle) in cases {
        assert!(doc.contains(from), "the doc no longer contains `{from}`: update this test");
        let bad = mismatches(&doc.replacen(from, to, 1), &layouts());
        assert!(
            bad.iter().any(|b| b.contains(needle)),
            "editing `{from}` → `{to}` gave {bad:?}, expected `{needle}`"
        );
    }
}

/// And a change in the code only: a layout with one field moved, as a new field would.
#[test]
fn a_change_in_the_code_only_is_caught() {
    let mut changed = layouts();
    let camera = changed.iter_mut().find(|l| l.c_name == "ecoself_camera_params").unwrap();
    camera.fields.push(("spare", camera.size, "f64"));
    camera.size += 8;
    let bad = mismatches(&io_md(), &changed);
    assert!(bad.iter().any(|b| b.contains("ecoself_camera_params: 264 bytes, code says 272")), "{bad:?}");
    assert!(bad.iter().any(|b| b.contains("ecoself_camera_params: fields differ")), "{bad:?}");
}
