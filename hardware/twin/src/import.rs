//! Logs with irregular time stamps (§4), resampled onto a uniform grid by linear
//! interpolation, never silently: the jitter removed is reported.

use std::path::Path;

use crate::actuator::period_steps;
use crate::csv::{numbered_lines, read_header, read_row, table_to_csv};
use crate::error::FileError;
use crate::measurement::Measurement;

/// How irregular the log was.
#[derive(Clone, Debug, PartialEq)]
pub struct Jitter {
    pub entries: usize,
    pub median_interval: f64,
    pub min_interval: f64,
    pub max_interval: f64,
    /// Standard deviation of the intervals, seconds.
    pub interval_std: f64,
    /// Samples of the uniform grid.
    pub samples: usize,
}

impl std::fmt::Display for Jitter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} log entries, intervals {:.2} to {:.2} ms (median {:.2} ms, standard deviation {:.2} ms), resampled to {} samples",
            self.entries,
            self.min_interval * 1e3,
            self.max_interval * 1e3,
            self.median_interval * 1e3,
            self.interval_std * 1e3,
            self.samples
        )
    }
}

/// Reads a log whose `time_column` increases but not uniformly, and resamples every other
/// column linearly onto `t = t_first + k·period` (no extrapolation). The result must be a
/// measurement (§4); nothing is returned unless all of it is valid.
pub fn import_log(
    text: &str,
    path: &Path,
    period: f64,
    time_column: &str,
) -> Result<(Measurement, Jitter), FileError> {
    period_steps(period).map_err(|m| FileError::new(path, m))?;
    let (header_line, columns) = read_header(text, path)?;
    let time = columns
        .iter()
        .position(|c| c == time_column)
        .ok_or_else(|| {
            FileError::new(
                path,
                format!(
                    "missing time column (the header has: {})",
                    columns.join(",")
                ),
            )
            .at_line(header_line)
            .field(time_column)
        })?;
    let mut rows: Vec<Vec<f64>> = Vec::new();
    for (line_no, line) in numbered_lines(text).skip(1) {
        let row = read_row(line, line_no, &columns, path)?;
        if let Some(prev) = rows.last() {
            if row[time] <= prev[time] {
                return Err(FileError::new(
                    path,
                    format!("time does not increase ({} then {})", prev[time], row[time]),
                )
                .at_line(line_no)
                .field(time_column));
            }
        }
        rows.push(row);
    }
    if rows.len() < 2 {
        return Err(FileError::new(
            path,
            "need at least two entries to resample",
        ));
    }
    let t: Vec<f64> = rows.iter().map(|r| r[time]).collect();
    let mut intervals: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
    let mean = intervals.iter().sum::<f64>() / intervals.len() as f64;
    let interval_std =
        (intervals.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / intervals.len() as f64).sqrt();
    intervals.sort_by(f64::total_cmp);
    let t0 = t[0];
    let span = t[t.len() - 1] - t0;
    // The largest count whose last point does not pass the last entry (1 ns of slack for
    // the decimal times).
    let samples = ((span + 1e-9) / period).floor() as usize + 1;
    if samples < 2 {
        return Err(FileError::new(
            path,
            format!("the log spans {span} s, less than one period of {period} s"),
        ));
    }
    let others: Vec<usize> = (0..columns.len()).filter(|&c| c != time).collect();
    let mut out_rows = Vec::with_capacity(samples);
    let mut seg = 0;
    for k in 0..samples {
        let tk = t0 + k as f64 * period;
        while seg + 2 < t.len() && t[seg + 1] < tk {
            seg += 1;
        }
        let (a, b) = (&rows[seg], &rows[seg + 1]);
        let f = ((tk - t[seg]) / (t[seg + 1] - t[seg])).clamp(0.0, 1.0);
        let mut row = vec![k as f64 * period];
        row.extend(others.iter().map(|&c| a[c] + f * (b[c] - a[c])));
        out_rows.push(row);
    }
    let out_columns: Vec<String> = std::iter::once("t".to_string())
        .chain(others.iter().map(|&c| columns[c].clone()))
        .collect();
    let csv = table_to_csv(&out_columns, out_rows.into_iter());
    let m = Measurement::parse(&csv, path)?;
    let jitter = Jitter {
        entries: t.len(),
        median_interval: intervals[intervals.len() / 2],
        min_interval: intervals[0],
        max_interval: intervals[intervals.len() - 1],
        interval_std,
        samples,
    };
    Ok((m, jitter))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_irregular_log_is_resampled_linearly() {
        let text = "timestamp,p_roll,q_roll\n0.0,0.0,0.0\n0.007,0.7,0.07\n0.012,1.2,0.12\n0.025,2.5,0.25\n";
        let (m, jitter) = import_log(text, Path::new("log.csv"), 0.01, "timestamp").unwrap();
        assert_eq!(m.len(), 3);
        assert_eq!(m.present, [false, false, false, true]);
        for (i, q) in m.positions.iter().enumerate() {
            assert!((q[3] - 0.1 * i as f64).abs() < 1e-12);
            assert!((m.goals[3].as_ref().unwrap()[i] - i as f64).abs() < 1e-12);
        }
        assert!(
            (jitter.max_interval - 0.013).abs() < 1e-12
                && (jitter.min_interval - 0.005).abs() < 1e-12
        );
    }

    #[test]
    fn a_log_going_back_in_time_is_refused_with_its_line() {
        let text = "t,u_yaw,q_yaw\n0.0,0,0\n0.02,0,0\n0.015,0,0\n";
        let e = import_log(text, Path::new("log.csv"), 0.01, "t").unwrap_err();
        assert_eq!((e.line, e.field.as_deref()), (Some(4), Some("t")), "{e}");
        assert!(e.message.contains("does not increase"), "{e}");
    }
}
