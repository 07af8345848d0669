//! [`export_csv`]: a parsed log as CSV files, named as pyulog's `ulog2csv`
//! names them.

use std::io::{self, Write};
use std::path::Path;

use super::UlogFile;

/// Writes each topic as `<dir>/<stem>_<topic>_<multi_id>.csv` (pyulog's
/// `ulog2csv` naming) and the log lines as `<stem>_messages.csv`.
/// Returns the files written.
pub fn export_csv(log: &UlogFile, dir: &Path, stem: &str) -> io::Result<Vec<std::path::PathBuf>> {
    std::fs::create_dir_all(dir)?;
    let mut written = vec![];
    for t in &log.topics {
        let path = dir.join(format!("{stem}_{}_{}.csv", t.name, t.multi_id));
        let mut w = io::BufWriter::new(std::fs::File::create(&path)?);
        writeln!(w, "{}", t.columns.join(","))?;
        for r in 0..t.len() {
            for (c, col) in t.data.iter().enumerate() {
                if c > 0 {
                    w.write_all(b",")?;
                }
                let v = col[r];
                if v.fract() == 0.0 && v.abs() < 1e15 {
                    write!(w, "{}", v as i64)?;
                } else {
                    write!(w, "{v}")?;
                }
            }
            w.write_all(b"\n")?;
        }
        w.flush()?;
        written.push(path);
    }
    let path = dir.join(format!("{stem}_messages.csv"));
    let mut w = io::BufWriter::new(std::fs::File::create(&path)?);
    writeln!(w, "timestamp,level,text")?;
    for (lvl, ts, text) in &log.messages {
        writeln!(w, "{ts},{},\"{}\"", *lvl as char, text.replace('"', "\"\""))?;
    }
    w.flush()?;
    written.push(path);
    Ok(written)
}
