//! The strict numeric CSV reader shared by measurement, trajectory and session files (§4):
//! one header line, then rows of numbers at a uniform period starting at `t = 0`. A bad file
//! is refused whole, with the line and column name of the first problem.

use std::path::Path;

use crate::actuator::STEP;
use crate::error::FileError;

/// Tolerance on sample times, seconds: far below 1 ms, far above text rounding.
const TIME_TOLERANCE: f64 = 1e-6;

/// A validated numeric table with a uniform time column `t`.
#[derive(Debug, Clone, PartialEq)]
pub struct Table {
    pub columns: Vec<String>,
    /// Row-major values, `rows[i][c]`.
    pub rows: Vec<Vec<f64>>,
    /// Sample period, seconds (a multiple of 1 ms).
    pub period: f64,
}

impl Table {
    pub fn column_index(&self, name: &str) -> Option<usize> {
        self.columns.iter().position(|c| c == name)
    }

    pub fn column(&self, name: &str) -> Option<Vec<f64>> {
        let c = self.column_index(name)?;
        Some(self.rows.iter().map(|r| r[c]).collect())
    }
}

/// The non-empty lines of a CSV text with their 1-based line numbers, header first.
pub fn numbered_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| (i + 1, l))
}

/// The header's line number and column names, checked: none empty, none twice.
pub fn read_header(text: &str, path: &Path) -> Result<(usize, Vec<String>), FileError> {
    let (header_line, header) = numbered_lines(text)
        .next()
        .ok_or_else(|| FileError::new(path, "empty file: no header line"))?;
    let columns: Vec<String> = header.split(',').map(|c| c.trim().to_string()).collect();
    for (i, c) in columns.iter().enumerate() {
        if c.is_empty() {
            return Err(
                FileError::new(path, format!("empty column name (column {})", i + 1))
                    .at_line(header_line),
            );
        }
        if columns[..i].contains(c) {
            return Err(FileError::new(path, "column appears twice")
                .at_line(header_line)
                .field(c.clone()));
        }
    }
    Ok((header_line, columns))
}

/// One data row: a finite number for every column, or the error naming line and column.
pub fn read_row(
    line: &str,
    line_no: usize,
    columns: &[String],
    path: &Path,
) -> Result<Vec<f64>, FileError> {
    let cells: Vec<&str> = line.split(',').collect();
    if cells.len() != columns.len() {
        return Err(FileError::new(
            path,
            format!("{} cells, the header has {}", cells.len(), columns.len()),
        )
        .at_line(line_no));
    }
    cells
        .iter()
        .zip(columns)
        .map(|(cell, name)| {
            let v: f64 = cell.trim().parse().map_err(|_| {
                FileError::new(path, format!("not a number: `{}`", cell.trim()))
                    .at_line(line_no)
                    .field(name.clone())
            })?;
            if !v.is_finite() {
                return Err(FileError::new(
                    path,
                    format!("not a finite number: `{}`", cell.trim()),
                )
                .at_line(line_no)
                .field(name.clone()));
            }
            Ok(v)
        })
        .collect()
}

/// Parses CSV text; `path` only labels errors. `required` columns must all be present.
pub fn parse_table(text: &str, path: &Path, required: &[&str]) -> Result<Table, FileError> {
    let (header_line, columns) = read_header(text, path)?;
    for r in std::iter::once("t").chain(required.iter().copied()) {
        if !columns.iter().any(|c| c == r) {
            return Err(FileError::new(
                path,
                format!("missing column (the header has: {})", columns.join(",")),
            )
            .at_line(header_line)
            .field(r));
        }
    }
    let t_col = columns
        .iter()
        .position(|c| c == "t")
        .expect("checked above");

    let mut rows: Vec<Vec<f64>> = Vec::new();
    let mut period = None;
    for (line_no, line) in numbered_lines(text).skip(1) {
        let row = read_row(line, line_no, &columns, path)?;
        let t = row[t_col];
        let i = rows.len();
        let time_error = |msg: String| FileError::new(path, msg).at_line(line_no).field("t");
        match (i, period) {
            (0, _) if t.abs() > TIME_TOLERANCE => {
                return Err(time_error(format!("time must start at 0, got {t}")));
            }
            (1, _) => {
                let p = t - rows[0][t_col];
                if p <= 0.0 {
                    return Err(time_error(format!(
                        "time does not increase ({} then {t})",
                        rows[0][t_col]
                    )));
                }
                let ms = p / STEP;
                if (ms - ms.round()).abs() * STEP > TIME_TOLERANCE || ms.round() < 1.0 {
                    return Err(time_error(format!(
                        "the sample period {p} s is not a multiple of 1 ms"
                    )));
                }
                period = Some(ms.round() * STEP);
            }
            (_, Some(p)) => {
                let prev = rows[i - 1][t_col];
                if t <= prev {
                    return Err(time_error(format!(
                        "time does not increase ({prev} then {t})"
                    )));
                }
                if (t - i as f64 * p).abs() > TIME_TOLERANCE {
                    return Err(time_error(format!(
                        "non-uniform time: expected {} (period {p} s), got {t}",
                        i as f64 * p
                    )));
                }
            }
            _ => {}
        }
        rows.push(row);
    }
    let period = period
        .ok_or_else(|| FileError::new(path, "need at least two samples to know the period"))?;
    Ok(Table {
        columns,
        rows,
        period,
    })
}

pub fn read_table(path: &Path, required: &[&str]) -> Result<Table, FileError> {
    let text = crate::error::read_text(path)?;
    parse_table(&text, path, required)
}

/// Writes a table as CSV text. Values use Rust's shortest round-trip form, so reading the
/// text back gives the same numbers bit for bit.
pub fn table_to_csv(columns: &[String], rows: impl Iterator<Item = Vec<f64>>) -> String {
    let mut out = columns.join(",");
    out.push('\n');
    for row in rows {
        let cells: Vec<String> = row.iter().map(|v| format!("{v}")).collect();
        out.push_str(&cells.join(","));
        out.push('\n');
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Table, FileError> {
        parse_table(text, Path::new("f.csv"), &["a"])
    }

    #[test]
    fn reads_a_good_table() {
        let t = parse("t,a,extra\n0,1.5,2\n0.01,2.5,3\n0.02,-1e-3,4\n").unwrap();
        assert_eq!(t.period, 0.01);
        assert_eq!(t.column("a").unwrap(), vec![1.5, 2.5, -1e-3]);
    }

    #[test]
    fn refuses_bad_tables_with_line_and_column() {
        let cases = [
            ("t,b\n0,1\n0.01,2\n", Some(1), Some("a"), "missing column"),
            ("t,a\n0,1\n0.01,x\n", Some(3), Some("a"), "not a number"),
            (
                "t,a\n0,1\n0.01,NaN\n",
                Some(3),
                Some("a"),
                "not a finite number",
            ),
            (
                "t,a\n0,1\n0.01,2\n0.025,3\n",
                Some(4),
                Some("t"),
                "non-uniform",
            ),
            (
                "t,a\n0,1\n0.01,2\n0.005,3\n",
                Some(4),
                Some("t"),
                "does not increase",
            ),
            (
                "t,a\n0,1\n0.0105,2\n",
                Some(3),
                Some("t"),
                "multiple of 1 ms",
            ),
            ("t,a\n0.5,1\n0.51,2\n", Some(2), Some("t"), "start at 0"),
            ("t,a\n0,1\n0.01\n", Some(3), None, "1 cells"),
            ("t,a,a\n0,1,1\n", Some(1), Some("a"), "twice"),
            ("t,a\n0,1\n", None, None, "at least two"),
            ("", None, None, "empty file"),
        ];
        for (text, line, field, msg) in cases {
            let e = parse(text).unwrap_err();
            assert_eq!(e.line, line, "{text:?}: {e}");
            assert_eq!(e.field.as_deref(), field, "{text:?}: {e}");
            assert!(e.message.contains(msg), "{text:?}: {e}");
        }
    }

    #[test]
    fn written_values_read_back_bit_for_bit() {
        let rows = vec![
            vec![0.0, 0.1 + 0.2],
            vec![0.001, -1.0 / 3.0],
            vec![0.002, 1e-300],
        ];
        let text = table_to_csv(&["t".into(), "a".into()], rows.clone().into_iter());
        assert_eq!(parse(&text).unwrap().rows, rows);
    }
}
