//! File output for the binaries and training: every write is checked and names its path, and a
//! regular file is replaced atomically (a temporary file beside it, synced, then renamed), so an
//! error or a kill leaves the old file whole. Devices and pipes (`/dev/null`, `/dev/full`, a
//! FIFO, or a symlink to one) cannot be renamed onto, so they are written directly and every
//! error is still reported.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// `path: error`, the form of every I/O error here.
pub fn err(path: &Path, e: impl std::fmt::Display) -> String {
    format!("{}: {e}", path.display())
}

/// Reads a whole file; the error names it.
pub fn read(path: &Path) -> Result<Vec<u8>, String> {
    std::fs::read(path).map_err(|e| err(path, e))
}

/// Where a write to `path` lands: the file a symlink points to, and whether that is a special
/// file (written in place) rather than a regular one or nothing yet (replaced atomically).
fn target(path: &Path) -> (PathBuf, bool) {
    match std::fs::metadata(path) {
        Ok(m) if !m.is_file() && !m.is_dir() => (path.to_path_buf(), true),
        Ok(_) => (
            std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf()),
            false,
        ),
        Err(_) => (path.to_path_buf(), false),
    }
}

/// Writes `path` with `fill`, atomically for regular files. On any error the temporary file is
/// removed and the old contents of `path` stay as they were.
pub fn write_with(
    path: &Path,
    fill: impl FnOnce(&mut dyn Write) -> Result<(), String>,
) -> Result<(), String> {
    let (target, special) = target(path);
    if special {
        let f = std::fs::OpenOptions::new()
            .write(true)
            .open(&target)
            .map_err(|e| err(path, e))?;
        let mut w = BufWriter::new(f);
        fill(&mut w).map_err(|e| err(path, e))?;
        return w.flush().map_err(|e| err(path, e));
    }
    if target.is_dir() {
        return Err(err(path, "is a directory"));
    }
    let name = target
        .file_name()
        .ok_or_else(|| err(path, "not a file name"))?;
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(name);
    tmp_name.push(format!(".tmp-{}", std::process::id()));
    let tmp = target.with_file_name(tmp_name);
    let result = (|| {
        let f = File::create(&tmp).map_err(|e| err(path, e))?;
        let mut w = BufWriter::new(f);
        fill(&mut w).map_err(|e| err(path, e))?;
        let f = w.into_inner().map_err(|e| err(path, e.error()))?;
        f.sync_all().map_err(|e| err(path, e))?;
        std::fs::rename(&tmp, &target).map_err(|e| err(path, e))
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Writes `bytes` to `path` as [`write_with`] does.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), String> {
    write_with(path, |w| w.write_all(bytes).map_err(|e| e.to_string()))
}

/// A PNG of 8-bit RGB pixels, encoded in memory and written as [`write_atomic`] does.
pub fn write_png(path: &Path, rgb: &[u8], width: u32, height: u32) -> Result<(), String> {
    use image::ImageEncoder;
    let mut png = Vec::new();
    image::codecs::png::PngEncoder::new(&mut png)
        .write_image(rgb, width, height, image::ExtendedColorType::Rgb8)
        .map_err(|e| err(path, e))?;
    write_atomic(path, &png)
}

/// An append-only line log (JSON lines); every write is checked and names the file.
pub struct LineLog {
    path: PathBuf,
    file: File,
}

impl LineLog {
    /// Opens `path` for appending, creating it.
    pub fn open(path: &Path) -> Result<Self, String> {
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(|e| err(path, e))?;
        Ok(Self {
            path: path.to_path_buf(),
            file,
        })
    }

    pub fn line(&mut self, text: impl std::fmt::Display) -> Result<(), String> {
        writeln!(self.file, "{text}").map_err(|e| err(&self.path, e))
    }

    /// Keeps only the lines `keep` accepts (a line cut short by a kill is dropped by the
    /// caller's parse), rewriting the file atomically.
    pub fn retain(path: &Path, keep: impl Fn(&str) -> bool) -> Result<(), String> {
        // A log that is a device or a pipe has no lines to keep (and may never end).
        if std::fs::metadata(path).is_ok_and(|m| !m.is_file()) {
            return Ok(());
        }
        let text = match std::fs::read(path) {
            Ok(b) => String::from_utf8_lossy(&b).into_owned(),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
            Err(e) => return Err(err(path, e)),
        };
        let kept: String = text
            .split_inclusive('\n')
            .filter(|l| l.ends_with('\n') && keep(l.trim_end()))
            .collect();
        if kept.len() == text.len() {
            return Ok(());
        }
        write_atomic(path, kept.as_bytes())
    }
}

/// A progress bar on stderr: `{what} [bar] pos/len {unit}, elapsed and time left`.
pub fn progress_bar(len: usize, what: &str, unit: &str) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(len as u64);
    let template =
        format!("{what} {{bar:30}} {{pos}}/{{len}} {unit}, {{elapsed}} spent, {{eta}} left");
    bar.set_style(
        indicatif::ProgressStyle::with_template(&template)
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("rpin-io-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn a_failed_write_leaves_the_old_file_and_no_temporary() {
        let d = scratch("fail");
        let p = d.join("out.json");
        std::fs::write(&p, "old").unwrap();
        let e = write_with(&p, |w| {
            w.write_all(b"half of the new").map_err(|e| e.to_string())?;
            Err("generation failed".into())
        })
        .unwrap_err();
        assert!(
            e.contains("out.json") && e.contains("generation failed"),
            "{e}"
        );
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "old");
        assert_eq!(std::fs::read_dir(&d).unwrap().count(), 1);
        write_atomic(&p, b"new").unwrap();
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "new");
        assert_eq!(std::fs::read_dir(&d).unwrap().count(), 1);
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn a_full_device_is_an_error_naming_it() {
        let e = write_atomic(Path::new("/dev/full"), &[0; 1 << 16]).unwrap_err();
        assert!(e.starts_with("/dev/full: "), "{e}");
        let mut log = LineLog::open(Path::new("/dev/full")).unwrap();
        let e = log.line("x".repeat(1 << 16)).unwrap_err();
        assert!(e.starts_with("/dev/full: "), "{e}");
        write_atomic(Path::new("/dev/null"), b"discarded").unwrap();
    }

    #[test]
    fn retain_cuts_the_log_and_drops_a_cut_line() {
        let d = scratch("log");
        let p = d.join("log.jsonl");
        std::fs::write(&p, "1\n2\n3\n4").unwrap();
        LineLog::retain(&p, |l| l.parse::<u32>().is_ok_and(|n| n <= 2)).unwrap();
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "1\n2\n");
        LineLog::retain(&d.join("absent.jsonl"), |_| true).unwrap();
        LineLog::retain(Path::new("/dev/zero"), |_| true).unwrap();
        let _ = std::fs::remove_dir_all(&d);
    }
}
