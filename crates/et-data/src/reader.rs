//! Reader for the 4-column `frame ped x y` text format used by ETH/UCY, SDD and our GCS export.

use std::path::Path;

use crate::error::{Error, Result};

/// One annotated point: a pedestrian's position in one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row {
    /// Frame id as written in the file (an integer stored as float in ETH/UCY).
    pub frame: f64,
    /// Pedestrian id as written in the file.
    pub ped: f64,
    /// x coordinate (metres for ETH/UCY, pixels for SDD and GCS).
    pub x: f64,
    /// y coordinate.
    pub y: f64,
    /// 1-based line number in the source file, kept for error messages.
    pub line: usize,
}

const COLUMNS: [&str; 4] = ["frame id", "pedestrian id", "x coordinate", "y coordinate"];

/// Parses the text of a `frame ped x y` file.
///
/// Columns may be separated by tabs or spaces; CRLF line ends, blank lines and a missing final
/// newline are accepted. `path` is only used in error messages.
///
/// ```
/// let rows = et_data::parse_rows("780\t1.0\t8.46\t3.59\r\n790 1 9.57 3.79", "example.txt".as_ref())?;
/// assert_eq!(rows.len(), 2);
/// assert_eq!((rows[1].frame, rows[1].x), (790.0, 9.57));
/// # Ok::<(), et_data::Error>(())
/// ```
pub fn parse_rows(text: &str, path: &Path) -> Result<Vec<Row>> {
    let mut rows = Vec::new();
    for (index, raw) in text.lines().enumerate() {
        let line = index + 1;
        let content = raw.trim();
        if content.is_empty() {
            continue;
        }
        let malformed = |expected: String, found: &str| Error::Malformed {
            path: path.to_path_buf(),
            line,
            expected,
            found: found.to_string(),
        };
        let fields: Vec<&str> = content.split_whitespace().collect();
        if fields.len() != COLUMNS.len() {
            return Err(malformed(format!("4 columns (frame ped x y), got {}", fields.len()), content));
        }
        let mut values = [0.0; 4];
        for ((value, field), name) in values.iter_mut().zip(&fields).zip(COLUMNS) {
            *value = field
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| malformed(format!("a finite number for the {name}"), field))?;
        }
        let [frame, ped, x, y] = values;
        rows.push(Row { frame, ped, x, y, line });
    }
    Ok(rows)
}

/// Reads and parses one `frame ped x y` file.
pub fn read_rows(path: &Path) -> Result<Vec<Row>> {
    let text = std::fs::read_to_string(path).map_err(|source| Error::Io { path: path.to_path_buf(), source })?;
    parse_rows(&text, path)
}
