//! Errors about files, naming the place: file, line, column and field.

use std::fmt;
use std::path::{Path, PathBuf};

/// Where in a file something went wrong. Every field that is known is shown.
#[derive(Debug, Clone, PartialEq)]
pub struct FileError {
    pub path: PathBuf,
    /// 1-based line.
    pub line: Option<usize>,
    /// 1-based column (characters), for text formats such as TOML.
    pub column: Option<usize>,
    /// The field: a CSV column name or a dotted TOML key.
    pub field: Option<String>,
    pub message: String,
}

impl FileError {
    pub fn new(path: &Path, message: impl Into<String>) -> Self {
        FileError {
            path: path.to_path_buf(),
            line: None,
            column: None,
            field: None,
            message: message.into(),
        }
    }

    pub fn at_line(mut self, line: usize) -> Self {
        self.line = Some(line);
        self
    }

    pub fn at_column(mut self, column: usize) -> Self {
        self.column = Some(column);
        self
    }

    pub fn field(mut self, field: impl Into<String>) -> Self {
        self.field = Some(field.into());
        self
    }

    /// Line and column of a byte offset in `text`.
    pub fn at_offset(self, text: &str, offset: usize) -> Self {
        let offset = offset.min(text.len());
        let before = &text[..offset];
        let line = before.matches('\n').count() + 1;
        let column = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
        self.at_line(line).at_column(column)
    }
}

impl fmt::Display for FileError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.path.display())?;
        if let Some(line) = self.line {
            write!(f, ":{line}")?;
            if let Some(col) = self.column {
                write!(f, ":{col}")?;
            }
        }
        write!(f, ": ")?;
        if let Some(field) = &self.field {
            write!(f, "{field}: ")?;
        }
        f.write_str(&self.message)
    }
}

impl std::error::Error for FileError {}

/// Reads a whole text file; the error names the file.
pub fn read_text(path: &Path) -> Result<String, FileError> {
    std::fs::read_to_string(path).map_err(|e| FileError::new(path, format!("cannot read: {e}")))
}

/// [`write_atomically`] with the error naming the file.
pub fn write_text(path: &Path, text: &str) -> Result<(), FileError> {
    write_atomically(path, text.as_bytes())
        .map_err(|e| FileError::new(path, format!("cannot write: {e}")))
}

/// Writes `contents` to `path` atomically: a temporary file beside it, then a rename, so a
/// reader never sees a half-written file and an interrupted write leaves the old one.
pub fn write_atomically(path: &Path, contents: &[u8]) -> std::io::Result<()> {
    write_atomically_as(path, contents, false)
}

/// [`write_atomically`] for a file only its owner may read (mode 0600 on Unix from the
/// moment it exists: a settings file that holds a password).
pub fn write_privately(path: &Path, contents: &[u8]) -> std::io::Result<()> {
    write_atomically_as(path, contents, true)
}

fn write_atomically_as(path: &Path, contents: &[u8], owner_only: bool) -> std::io::Result<()> {
    use std::io::Write;
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{name}.partial-{}", std::process::id()));
    let result = (|| {
        // A leftover from a crash keeps its own mode; the file is made anew.
        let _ = std::fs::remove_file(&tmp);
        let mut options = std::fs::OpenOptions::new();
        options.write(true).create(true).truncate(true);
        #[cfg(unix)]
        if owner_only {
            use std::os::unix::fs::OpenOptionsExt;
            options.mode(0o600);
        }
        #[cfg(not(unix))]
        let _ = owner_only;
        let mut f = options.open(&tmp)?;
        f.write_all(contents)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn offsets_become_line_and_column() {
        let e = FileError::new(Path::new("m.toml"), "bad")
            .at_offset("ab\ncdé\nxyz", 9)
            .field("joints.yaw");
        assert_eq!((e.line, e.column), (Some(3), Some(2)));
        assert_eq!(e.to_string(), "m.toml:3:2: joints.yaw: bad");
    }
}
