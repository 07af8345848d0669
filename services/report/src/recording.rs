//! Reading numeric CSV recordings (`.csv` or `.csv.gz`) for offline work:
//! replay, calibration, identification. Columns are found by header name,
//! extra columns are ignored, and every problem names the line and column.

use std::fs::File;
use std::io::{BufReader, Read};
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum InputError {
    #[error("{path}: {source}")]
    Open {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: line 1: missing column(s) {missing}; the header has: {header}")]
    MissingColumns {
        path: PathBuf,
        missing: String,
        header: String,
    },
    #[error("{path}: line {line}, column {column} ({name}): {message}")]
    Cell {
        path: PathBuf,
        line: u64,
        column: usize,
        name: String,
        message: String,
    },
    #[error("{path}: line {line}: {message}")]
    Line {
        path: PathBuf,
        line: u64,
        message: String,
    },
    #[error("{path}: {message}")]
    Content { path: PathBuf, message: String },
}

/// The requested columns of a CSV file, row-major, in the requested order.
#[derive(Debug, Clone)]
pub struct Table {
    pub columns: Vec<String>,
    pub rows: Vec<Vec<f64>>,
    /// 1-based file line of each row (for messages about a row).
    pub lines: Vec<u64>,
}

impl Table {
    /// Index of a requested column.
    pub fn col(&self, name: &str) -> Option<usize> {
        self.columns.iter().position(|c| c == name)
    }
}

/// The most bytes (after decompression) a recording may have: a gzip bomb
/// or a file without line ends stops here with an error instead of
/// growing one record until memory runs out.
pub const MAX_INPUT_BYTES: u64 = 1 << 30;
/// The most data rows kept (each costs a vector; an hour at 1 kHz is 3.6 M).
pub const MAX_ROWS: usize = 10_000_000;

/// The longest line: the CSV reader holds a whole record in memory.
pub const MAX_LINE_BYTES: u64 = 1 << 20;

/// A reader that fails once more than `left` bytes came through, or a line
/// grows past [`MAX_LINE_BYTES`].
struct Bounded<R> {
    inner: R,
    left: u64,
    line: u64,
}

impl<R> Bounded<R> {
    fn new(inner: R) -> Self {
        Self {
            inner,
            left: MAX_INPUT_BYTES,
            line: 0,
        }
    }
}

fn reader<R: Read>(r: R) -> csv::Reader<R> {
    csv::ReaderBuilder::new()
        .has_headers(true)
        .trim(csv::Trim::All)
        .flexible(false)
        .from_reader(r)
}

impl<R: Read> Read for Bounded<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        if self.left == 0 {
            // one byte more tells a file of exactly the limit from a longer one
            let mut probe = [0u8; 1];
            return match self.inner.read(&mut probe)? {
                0 => Ok(0),
                _ => Err(std::io::Error::other(format!(
                    "more than {MAX_INPUT_BYTES} bytes (after decompression): not read"
                ))),
            };
        }
        let n = buf.len().min(self.left.min(usize::MAX as u64) as usize);
        let got = self.inner.read(&mut buf[..n])?;
        self.left -= got as u64;
        self.line = match buf[..got].iter().rposition(|&b| b == b'\n') {
            Some(i) => (got - i - 1) as u64,
            None => self.line + got as u64,
        };
        if self.line > MAX_LINE_BYTES {
            return Err(std::io::Error::other(format!(
                "a line longer than {MAX_LINE_BYTES} bytes: not a recording"
            )));
        }
        Ok(got)
    }
}

fn open(path: &Path) -> Result<Box<dyn Read>, InputError> {
    let file = File::open(path).map_err(|source| InputError::Open {
        path: path.to_path_buf(),
        source,
    })?;
    let reader = BufReader::new(file);
    if path.extension().is_some_and(|e| e == "gz") {
        Ok(Box::new(Bounded::new(flate2::read::MultiGzDecoder::new(
            reader,
        ))))
    } else {
        Ok(Box::new(Bounded::new(reader)))
    }
}

/// Reads the columns `required` (and `optional` where present) of `path`.
///
/// Values must parse as numbers; `NaN` is accepted only in columns listed in
/// `nan_ok` (e.g. ground truth with hidden markers).
pub fn read_columns(
    path: &Path,
    required: &[&str],
    optional: &[&str],
    nan_ok: &[&str],
) -> Result<Table, InputError> {
    columns_of(path, reader(open(path)?), required, optional, nan_ok)
}

/// [`read_columns`] on bytes already in memory (`origin` names them in
/// errors): what the fuzz target and the corpus replay drive.
pub fn parse_columns(
    origin: &Path,
    bytes: &[u8],
    required: &[&str],
    optional: &[&str],
    nan_ok: &[&str],
) -> Result<Table, InputError> {
    columns_of(
        origin,
        reader(Bounded::new(bytes)),
        required,
        optional,
        nan_ok,
    )
}

fn columns_of<R: Read>(
    path: &Path,
    mut rdr: csv::Reader<R>,
    required: &[&str],
    optional: &[&str],
    nan_ok: &[&str],
) -> Result<Table, InputError> {
    let header = rdr.headers().map_err(|e| csv_error(path, e))?.clone();
    let find = |name: &str| header.iter().position(|h| h == name);

    let missing: Vec<&str> = required
        .iter()
        .copied()
        .filter(|c| find(c).is_none())
        .collect();
    if !missing.is_empty() {
        return Err(InputError::MissingColumns {
            path: path.to_path_buf(),
            missing: missing.join(", "),
            header: header.iter().collect::<Vec<_>>().join(","),
        });
    }
    let mut names = Vec::new();
    let mut idx = Vec::new();
    for name in required.iter().chain(optional.iter()) {
        if let Some(i) = find(name) {
            names.push(name.to_string());
            idx.push(i);
        }
    }

    let mut rows = Vec::new();
    let mut lines = Vec::new();
    let mut record = csv::StringRecord::new();
    loop {
        match rdr.read_record(&mut record) {
            Ok(false) => break,
            Ok(true) => {}
            Err(e) => {
                // an I/O error (a limit above) carries no position: the next line
                let next = lines.last().map_or(2, |l| l + 1);
                return Err(match csv_error(path, e) {
                    InputError::Line {
                        path,
                        line: 0,
                        message,
                    } => InputError::Line {
                        path,
                        line: next,
                        message,
                    },
                    other => other,
                });
            }
        }
        let line = record.position().map_or(0, |p| p.line());
        if rows.len() == MAX_ROWS {
            return Err(InputError::Line {
                path: path.to_path_buf(),
                line,
                message: format!("more than {MAX_ROWS} data rows: not read"),
            });
        }
        let mut row = Vec::with_capacity(idx.len());
        for (name, &i) in names.iter().zip(&idx) {
            let cell = record.get(i).unwrap_or("");
            let value: f64 = cell.parse().map_err(|_| InputError::Cell {
                path: path.to_path_buf(),
                line,
                column: i + 1,
                name: name.clone(),
                message: format!("{cell:?} is not a number"),
            })?;
            let allowed_nan = value.is_nan() && nan_ok.contains(&name.as_str());
            if !(value.is_finite() || allowed_nan) {
                return Err(InputError::Cell {
                    path: path.to_path_buf(),
                    line,
                    column: i + 1,
                    name: name.clone(),
                    message: format!("{cell:?} is not a finite number"),
                });
            }
            row.push(value);
        }
        rows.push(row);
        lines.push(line);
    }
    if rows.is_empty() {
        return Err(InputError::Content {
            path: path.to_path_buf(),
            message: "no data rows".into(),
        });
    }
    Ok(Table {
        columns: names,
        rows,
        lines,
    })
}

fn csv_error(path: &Path, e: csv::Error) -> InputError {
    let line = e.position().map_or(0, |p| p.line());
    let message = match e.kind() {
        csv::ErrorKind::UnequalLengths {
            expected_len, len, ..
        } => format!("{len} fields where the header has {expected_len}"),
        csv::ErrorKind::Utf8 { .. } => "not valid UTF-8 text".to_string(),
        csv::ErrorKind::Io(io) => io.to_string(),
        _ => e.to_string(),
    };
    InputError::Line {
        path: path.to_path_buf(),
        line,
        message,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    fn write(name: &str, text: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("quad-io-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join(name);
        std::fs::File::create(&p)
            .unwrap()
            .write_all(text.as_bytes())
            .unwrap();
        p
    }

    #[test]
    fn reads_requested_columns_in_order_and_ignores_others() {
        let p = write("ok.csv", "t_s,extra,gx\n0.0,9,1.5\n0.1,9,2.5\n");
        let t = read_columns(&p, &["t_s", "gx"], &["gy"], &[]).unwrap();
        assert_eq!(t.columns, ["t_s", "gx"]);
        assert_eq!(t.rows, vec![vec![0.0, 1.5], vec![0.1, 2.5]]);
        assert_eq!(t.lines, vec![2, 3]);
    }

    #[test]
    fn a_bad_cell_names_line_and_column() {
        let p = write("bad.csv", "t_s,gx\n0.0,1\n0.1,abc\n");
        let e = read_columns(&p, &["t_s", "gx"], &[], &[])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("line 3") && e.contains("column 2") && e.contains("gx"),
            "{e}"
        );
    }

    #[test]
    fn missing_columns_and_short_rows_are_reported() {
        let p = write("miss.csv", "t_s,gx\n0.0,1\n");
        let e = read_columns(&p, &["t_s", "gy"], &[], &[])
            .unwrap_err()
            .to_string();
        assert!(e.contains("gy"), "{e}");
        let p = write("short.csv", "t_s,gx\n0.0,1\n0.1\n");
        let e = read_columns(&p, &["t_s", "gx"], &[], &[])
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 3"), "{e}");
    }

    #[test]
    fn a_gzip_bomb_and_an_endless_line_stop_with_an_error_naming_the_line() {
        let dir = std::env::temp_dir().join(format!("quad-io-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("bomb.csv.gz");
        let f = std::fs::File::create(&p).unwrap();
        let mut gz = flate2::write::GzEncoder::new(f, flate2::Compression::best());
        gz.write_all(b"t_s,gx\n0,1\n").unwrap();
        let zeros = vec![b'0'; 1 << 16];
        for _ in 0..(MAX_LINE_BYTES as usize / zeros.len() + 2) {
            gz.write_all(&zeros).unwrap();
        }
        gz.finish().unwrap();
        assert!(std::fs::metadata(&p).unwrap().len() < 64 << 10);
        let e = read_columns(&p, &["t_s", "gx"], &[], &[])
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 3") && e.contains("longer than"), "{e}");
    }

    #[test]
    fn nan_only_where_allowed() {
        let p = write("nan.csv", "t_s,qw\n0.0,NaN\n");
        assert!(read_columns(&p, &["t_s", "qw"], &[], &["qw"]).is_ok());
        assert!(read_columns(&p, &["t_s", "qw"], &[], &[]).is_err());
    }

    #[test]
    fn reads_gzip() {
        let dir = std::env::temp_dir().join(format!("quad-io-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("z.csv.gz");
        let f = std::fs::File::create(&p).unwrap();
        let mut gz = flate2::write::GzEncoder::new(f, flate2::Compression::fast());
        gz.write_all(b"a,b\n1,2\n").unwrap();
        gz.finish().unwrap();
        let t = read_columns(&p, &["b"], &[], &[]).unwrap();
        assert_eq!(t.rows, vec![vec![2.0]]);
    }
}
