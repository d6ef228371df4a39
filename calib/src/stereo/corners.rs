//! The corners CSV: board-corner detections from any detector, one per line, with a header
//! naming the columns `view`, `camera`, `i`, `j`, `u`, `v` (any order; other columns are
//! ignored). `view` labels one board placement (a non-negative integer shared by every
//! camera's detections of it), `camera` numbers the cameras from 1, `i`, `j` are the
//! corner's board row and column from 0, `u`, `v` its pixel (origin at the top-left pixel's
//! centre, as OpenCV). Blank lines and lines starting with `#` are skipped. Parsing is
//! pure: the caller reads the file.

use super::Corner;
use nalgebra::Point2;
use thiserror::Error;

/// The required columns, in the order documented.
pub const COLUMNS: [&str; 6] = ["view", "camera", "i", "j", "u", "v"];

/// A malformed corners CSV; lines are numbered from 1.
#[derive(Clone, Debug, PartialEq, Eq, Error)]
pub enum CornersError {
    #[error("corners CSV is empty: expected a header line `view,camera,i,j,u,v`")]
    MissingHeader,
    #[error("line {line}: header lacks the column `{column}` (need view,camera,i,j,u,v)")]
    MissingColumn { line: usize, column: &'static str },
    #[error("line {line}: header names the column `{column}` twice")]
    DuplicateColumn { line: usize, column: String },
    #[error("line {line}: {found} fields, but the header has {expected}")]
    FieldCount { line: usize, expected: usize, found: usize },
    #[error("line {line}, column `{column}`: `{value}` is not {expected}")]
    BadValue { line: usize, column: &'static str, value: String, expected: &'static str },
    #[error("line {line}, column `camera`: cameras are numbered from 1, got 0")]
    CameraZero { line: usize },
}

fn fields(line: &str) -> Vec<&str> {
    line.split(',').map(str::trim).collect()
}

fn is_skipped(line: &str) -> bool {
    let t = line.trim();
    t.is_empty() || t.starts_with('#')
}

/// Parses a corners CSV into detections (`Corner::camera` 0-based).
pub fn parse(text: &str) -> Result<Vec<Corner>, CornersError> {
    let mut lines = text.lines().enumerate().map(|(n, l)| (n + 1, l)).filter(|(_, l)| !is_skipped(l));
    let (header_line, header) = lines.next().ok_or(CornersError::MissingHeader)?;
    let names = fields(header);
    for (k, name) in names.iter().enumerate() {
        if names[..k].contains(name) {
            return Err(CornersError::DuplicateColumn { line: header_line, column: name.to_string() });
        }
    }
    let mut index = [0usize; 6];
    for (slot, column) in index.iter_mut().zip(COLUMNS) {
        *slot = names
            .iter()
            .position(|n| *n == column)
            .ok_or(CornersError::MissingColumn { line: header_line, column })?;
    }
    let mut corners = Vec::new();
    for (line, text) in lines {
        let f = fields(text);
        if f.len() != names.len() {
            return Err(CornersError::FieldCount { line, expected: names.len(), found: f.len() });
        }
        let bad = |k: usize, expected: &'static str| CornersError::BadValue {
            line,
            column: COLUMNS[k],
            value: f[index[k]].to_string(),
            expected,
        };
        let integer = |k: usize| f[index[k]].parse::<u32>().map_err(|_| bad(k, "a non-negative integer"));
        let real = |k: usize| {
            f[index[k]].parse::<f64>().ok().filter(|x| x.is_finite()).ok_or_else(|| bad(k, "a finite number"))
        };
        let camera = integer(1)?;
        if camera == 0 {
            return Err(CornersError::CameraZero { line });
        }
        corners.push(Corner {
            view: integer(0)?,
            camera: camera as usize - 1,
            i: integer(2)? as usize,
            j: integer(3)? as usize,
            pixel: Point2::new(real(4)?, real(5)?),
        });
    }
    Ok(corners)
}

/// Writes detections as a corners CSV that `parse` reads back exactly (shortest
/// round-tripping float formatting).
pub fn write(corners: &[Corner]) -> String {
    let mut out = COLUMNS.join(",");
    out.push('\n');
    for c in corners {
        out.push_str(&format!("{},{},{},{},{},{}\n", c.view, c.camera + 1, c.i, c.j, c.pixel.x, c.pixel.y));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_any_column_order_with_comments_and_extra_columns() {
        let text = "# from my detector\nscore,u,v,view,camera,i,j\n0.9, 101.5,200.25,3,2,0,4\n\n0.8,1e2,-3,3,1,1,0\n";
        let c = parse(text).unwrap();
        assert_eq!(c.len(), 2);
        assert_eq!(c[0], Corner { view: 3, camera: 1, i: 0, j: 4, pixel: Point2::new(101.5, 200.25) });
        assert_eq!(c[1].camera, 0);
        assert_eq!(c[1].pixel, Point2::new(100.0, -3.0));
    }

    #[test]
    fn round_trips_exactly() {
        let corners = vec![
            Corner { view: 0, camera: 0, i: 1, j: 2, pixel: Point2::new(0.1 + 0.2, 1.0 / 3.0) },
            Corner { view: 7, camera: 2, i: 5, j: 0, pixel: Point2::new(639.999_999_999, 1e-7) },
        ];
        assert_eq!(parse(&write(&corners)).unwrap(), corners);
    }

    #[test]
    fn errors_name_line_column_and_cause() {
        let h = "view,camera,i,j,u,v\n";
        assert_eq!(parse(""), Err(CornersError::MissingHeader));
        assert_eq!(parse("view,camera,i,u,v\n"), Err(CornersError::MissingColumn { line: 1, column: "j" }));
        assert_eq!(
            parse("view,camera,i,j,u,v,u\n"),
            Err(CornersError::DuplicateColumn { line: 1, column: "u".into() })
        );
        assert_eq!(
            parse(&format!("{h}0,1,2,3,4\n")),
            Err(CornersError::FieldCount { line: 2, expected: 6, found: 5 })
        );
        let e = parse(&format!("{h}# c\n0,1,2,3,4,nan\n")).unwrap_err();
        assert_eq!(
            e,
            CornersError::BadValue { line: 3, column: "v", value: "nan".into(), expected: "a finite number" }
        );
        assert_eq!(e.to_string(), "line 3, column `v`: `nan` is not a finite number");
        assert!(matches!(
            parse(&format!("{h}0,1,-2,3,4,5\n")),
            Err(CornersError::BadValue { column: "i", .. })
        ));
        assert_eq!(parse(&format!("{h}0,0,2,3,4,5\n")), Err(CornersError::CameraZero { line: 2 }));
    }
}
