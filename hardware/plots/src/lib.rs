//! What every report and figure shares: the font plotters draws text with ([`font`]), a white
//! PNG canvas with that font registered ([`canvas`]), axis ranges with a margin
//! ([`padded_range`]), and the errors and file writes of
//! a report directory ([`draw_error`], [`put`]).
//!
//! This crate knows how pictures are drawn, never what they show: the rig's calibration
//! report, the Fig. 6–8 figures and the study report each build their own charts on it.

use std::fmt::Debug;
use std::path::{Path, PathBuf};

use plotters::coord::Shift;
use plotters::prelude::*;
use twin::error::{FileError, write_atomically};

pub mod font;

/// A PNG drawing area.
pub type Canvas<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

/// A `width × height` PNG canvas at `path`, white, with the plot font registered.
pub fn canvas(path: &Path, size: (u32, u32)) -> Result<Canvas<'_>, FileError> {
    font::register().map_err(|m| FileError::new(path, m))?;
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(draw_error(path))?;
    Ok(root)
}

/// The range of the finite `values` with 5 % of its width added on each side; (-1, 1) when
/// there is none, so that an empty series still draws.
pub fn padded_range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    if !lo.is_finite() {
        return (-1.0, 1.0);
    }
    let pad = ((hi - lo) * 0.05).max(1e-9);
    (lo - pad, hi + pad)
}

/// Turns a plotters error into a [`FileError`] naming the picture being drawn.
pub fn draw_error<E: Debug>(path: &Path) -> impl Fn(E) -> FileError + '_ {
    move |e| FileError::new(path, format!("cannot draw the plot: {e:?}"))
}

/// Writes `text` to `dir/name` atomically and adds the path to `written`.
pub fn put(
    dir: &Path,
    name: &str,
    text: &str,
    written: &mut Vec<PathBuf>,
) -> Result<(), FileError> {
    let p = dir.join(name);
    write_atomically(&p, text.as_bytes())
        .map_err(|e| FileError::new(&p, format!("cannot write: {e}")))?;
    written.push(p);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn padded_range_pads_finite_values_and_survives_none() {
        assert_eq!(padded_range([f64::NAN].into_iter()), (-1.0, 1.0));
        let (lo, hi) = padded_range([0.0, 10.0, f64::INFINITY].into_iter());
        assert!((lo + 0.5).abs() < 1e-12 && (hi - 10.5).abs() < 1e-12);
    }

    #[test]
    fn a_canvas_in_a_missing_directory_names_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("absent/plot.png");
        let result =
            canvas(&path, (64, 48)).and_then(|root| root.present().map_err(draw_error(&path)));
        let err = result.expect_err("the directory does not exist");
        assert!(err.to_string().contains("plot.png"), "{err}");
    }
}
