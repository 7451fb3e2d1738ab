//! File helpers: every output is written whole or not at all, through files nobody else
//! can plant; inputs are regular files read with bounds; a run folder is locked while a
//! run writes to it.

use crate::error::{Error, Result};
use std::fs::{File, OpenOptions};
use std::io::{ErrorKind, Write};
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// The most characters of a file's content an error message quotes.
pub const QUOTE_CHARS: usize = 48;

static TEMP_COUNTER: AtomicU64 = AtomicU64::new(0);

/// Creates a fresh temporary file beside `path`, exclusively: `create_new` fails on any
/// existing entry, a planted symbolic link included, so it never writes through one.
pub(crate) fn create_temp(dir: &Path, name: &str) -> std::io::Result<(PathBuf, File)> {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.subsec_nanos());
    let mut last = None;
    for _ in 0..1000 {
        let n = TEMP_COUNTER.fetch_add(1, Ordering::Relaxed);
        let tmp = dir.join(format!(".{name}.{}.{n}.{nanos:09}.tmp", std::process::id()));
        match OpenOptions::new().write(true).create_new(true).open(&tmp) {
            Ok(f) => return Ok((tmp, f)),
            Err(e) if e.kind() == ErrorKind::AlreadyExists => last = Some(e),
            Err(e) => return Err(e),
        }
    }
    Err(last.unwrap_or_else(|| ErrorKind::AlreadyExists.into()))
}

/// Writes `bytes` to `path` through a temporary file in the same folder and a rename, so
/// a reader (or a crash) never sees a half-written file. A link at `path` itself is
/// replaced, not followed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let name = path
        .file_name()
        .ok_or_else(|| Error::invalid("path", format!("{} names no file", path.display())))?;
    let (tmp, mut f) = create_temp(dir, &name.to_string_lossy()).map_err(|e| Error::io(dir, e))?;
    let result = (|| {
        f.write_all(bytes)?;
        f.sync_all()?;
        drop(f);
        std::fs::rename(&tmp, path)
    })();
    result.map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        Error::io(path, e)
    })
}

/// The memory the system says is available (`MemAvailable`), where it says.
pub(crate) fn available_memory() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024.0)
}

/// The process's address-space limit (`ulimit -v`, `prlimit --as`), where one is set.
fn address_limit() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/self/limits").ok()?;
    let line = text.lines().find(|l| l.starts_with("Max address space"))?;
    line.split_whitespace().nth(3)?.parse().ok()
}

/// What one input may take in memory, given what is `available`: no more than that, the
/// address-space limit, and `isize::MAX`.
pub(crate) fn memory_budget_of(available: Option<f64>) -> f64 {
    available
        .unwrap_or(f64::INFINITY)
        .min(address_limit().unwrap_or(f64::INFINITY))
        .min(isize::MAX as f64)
}

/// [`memory_budget_of`] what the system says is available now.
pub(crate) fn memory_budget() -> f64 {
    memory_budget_of(available_memory())
}

/// Refuses `path` unless it is a regular file (following links), before any reader opens
/// it: for readers that open paths themselves (candle's NumPy reader), where
/// [`open_regular`] cannot hand them the file.
pub fn check_regular(path: &Path) -> Result<()> {
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    if meta.is_file() {
        return Ok(());
    }
    let what = match meta.file_type().is_dir() {
        true => "a folder",
        false => "not a regular file (a FIFO, socket or device)",
    };
    Err(Error::io(
        path,
        std::io::Error::new(ErrorKind::InvalidInput, what),
    ))
}

/// `path` resolved (links followed), refused unless it lies inside `root` (resolved too):
/// a link in a data folder to a file elsewhere would have a run read what the folder the
/// spec names does not hold.
pub fn contained_in(root: &Path, path: &Path) -> Result<PathBuf> {
    let real_root = std::fs::canonicalize(root).map_err(|e| Error::io(root, e))?;
    let real = std::fs::canonicalize(path).map_err(|e| Error::io(path, e))?;
    if real.starts_with(&real_root) {
        return Ok(real);
    }
    Err(Error::io(
        path,
        std::io::Error::new(
            ErrorKind::InvalidInput,
            format!(
                "resolves to {}, outside the data folder {}: a link out of it is not followed",
                real.display(),
                real_root.display()
            ),
        ),
    ))
}

/// Opens `path` for reading if it is a regular file of at most `max_bytes` bytes (a FIFO
/// would block, a device never ends, a folder is no input).
pub fn open_regular(path: &Path, max_bytes: u64) -> Result<File> {
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    let kind = |m: &std::fs::Metadata| {
        let t = m.file_type();
        if t.is_dir() {
            "a folder"
        } else {
            "not a regular file (a FIFO, socket or device)"
        }
    };
    if !meta.is_file() {
        return Err(Error::io(
            path,
            std::io::Error::new(ErrorKind::InvalidInput, kind(&meta)),
        ));
    }
    // Without blocking: a FIFO swapped in after the check would wait for a writer.
    let file = std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NONBLOCK)
        .open(path)
        .map_err(|e| Error::io(path, e))?;
    // Checked again on the handle: the path may have been swapped in between.
    let meta = file.metadata().map_err(|e| Error::io(path, e))?;
    if !meta.is_file() {
        return Err(Error::io(
            path,
            std::io::Error::new(ErrorKind::InvalidInput, kind(&meta)),
        ));
    }
    if meta.len() > max_bytes {
        return Err(Error::io(
            path,
            std::io::Error::new(
                ErrorKind::InvalidInput,
                format!(
                    "{} bytes is more than the {} this input may have",
                    meta.len(),
                    max_bytes
                ),
            ),
        ));
    }
    Ok(file)
}

/// Refuses a whole-file read of `size` bytes that this process could not hold.
fn within_budget(path: &Path, size: u64) -> Result<()> {
    let budget = memory_budget();
    if size as f64 <= budget {
        return Ok(());
    }
    Err(Error::io(
        path,
        std::io::Error::new(
            ErrorKind::InvalidInput,
            format!("{size} bytes, more than the {budget:.3e} this process can have in memory"),
        ),
    ))
}

/// Reads a whole regular file of at most `max_bytes`, naming the file on failure.
pub fn read_bytes(path: &Path, max_bytes: u64) -> Result<Vec<u8>> {
    let mut file = open_regular(path, max_bytes)?;
    within_budget(path, file.metadata().map_err(|e| Error::io(path, e))?.len())?;
    let mut out = Vec::new();
    std::io::Read::read_to_end(&mut file, &mut out).map_err(|e| Error::io(path, e))?;
    Ok(out)
}

/// Reads a whole safetensors file after judging its header: the 8-byte header length
/// must be plausible (at most 100 MB, within the file) and the header a JSON object, all
/// read before the rest, so a large file that is not one (a sparse file of zeros, say) is
/// refused after 8 bytes instead of being read whole.
pub fn read_safetensors(path: &Path) -> Result<Vec<u8>> {
    let mut file = open_regular(path, u64::MAX)?;
    let size = file.metadata().map_err(|e| Error::io(path, e))?.len();
    let bad = |reason: String| {
        Error::io(
            path,
            std::io::Error::new(
                ErrorKind::InvalidData,
                format!("not a safetensors file: {reason}"),
            ),
        )
    };
    let mut len = [0u8; 8];
    std::io::Read::read_exact(&mut file, &mut len)
        .map_err(|_| bad(format!("{size} bytes, shorter than its header length")))?;
    let n = u64::from_le_bytes(len);
    if !(2..=100_000_000).contains(&n) || n > size - 8 {
        return Err(bad(format!("a header of {n} bytes in a file of {size}")));
    }
    within_budget(path, size)?;
    let mut out = Vec::with_capacity(usize::try_from(size).unwrap_or(0));
    out.extend_from_slice(&len);
    let mut header = vec![0u8; n as usize];
    std::io::Read::read_exact(&mut file, &mut header).map_err(|e| Error::io(path, e))?;
    if header.first() != Some(&b'{') || std::str::from_utf8(&header).is_err() {
        return Err(bad("its header is not a JSON object".into()));
    }
    out.extend_from_slice(&header);
    std::io::Read::read_to_end(&mut file, &mut out).map_err(|e| Error::io(path, e))?;
    Ok(out)
}

/// Reads a whole text file (a spec: at most 4 MiB), naming the file on failure.
pub fn read_text(path: &Path) -> Result<String> {
    let bytes = read_bytes(path, 4 << 20)?;
    String::from_utf8(bytes).map_err(|e| {
        Error::io(
            path,
            std::io::Error::new(
                ErrorKind::InvalidData,
                format!("not UTF-8 text (byte {})", e.utf8_error().valid_up_to()),
            ),
        )
    })
}

/// `text` as an error may quote it: at most [`QUOTE_CHARS`] characters, control
/// characters escaped, an ellipsis where it was cut.
pub fn quote(text: &str) -> String {
    let mut out = String::new();
    for (i, c) in text.chars().enumerate() {
        if i == QUOTE_CHARS {
            out.push('…');
            break;
        }
        if c.is_control() || c == '\u{feff}' {
            out.extend(c.escape_default());
        } else {
            out.push(c);
        }
    }
    out
}

/// An error if `path` exists as anything but a regular file (or, unless `no_links`, a
/// symbolic link, which a write replaces).
fn planted(path: &Path, no_links: bool) -> Result<()> {
    let Ok(meta) = std::fs::symlink_metadata(path) else {
        return Ok(());
    };
    let kind = meta.file_type();
    if kind.is_file() || (kind.is_symlink() && !no_links) {
        return Ok(());
    }
    let what = if kind.is_symlink() {
        "a link"
    } else if kind.is_dir() {
        "a folder"
    } else {
        "a FIFO, socket or device"
    };
    Err(Error::io(
        path,
        std::io::Error::new(
            ErrorKind::InvalidInput,
            format!("{what} is in the place of this output; move it away"),
        ),
    ))
}

/// Removes the temporaries that a killed writer left in `dir` (`.<name>.<pid>.<n>.<ns>.tmp`,
/// regular files only). Called with the folder's lock held, so no live writer owns them.
fn remove_stale_temporaries(dir: &Path) -> Result<()> {
    let entries = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    for entry in entries.flatten() {
        let name = entry.file_name();
        let name = name.to_string_lossy();
        let Some(inner) = name.strip_prefix('.').and_then(|n| n.strip_suffix(".tmp")) else {
            continue;
        };
        let parts: Vec<&str> = inner.rsplitn(4, '.').collect();
        let numeric = parts.len() == 4
            && parts[..3]
                .iter()
                .all(|p| !p.is_empty() && p.bytes().all(|b| b.is_ascii_digit()));
        if numeric && entry.file_type().is_ok_and(|t| t.is_file()) {
            let path = entry.path();
            std::fs::remove_file(&path).map_err(|e| Error::io(&path, e))?;
        }
    }
    Ok(())
}

/// A run's output folder, created, checked writable and locked for as long as this
/// value lives, so two runs never write into one folder at once.
#[derive(Debug)]
pub struct RunFolder {
    dir: PathBuf,
    _lock: File,
}

impl RunFolder {
    /// Creates `dir` if needed and takes its lock (the file `.lock` inside). Fails at once
    /// when the folder cannot be written or another run holds it.
    pub fn lock(dir: impl Into<PathBuf>) -> Result<Self> {
        let dir = dir.into();
        std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
        let path = dir.join(".lock");
        // A FIFO would block the open, a link would lock (and create) a file elsewhere.
        planted(&path, true)?;
        let lock = OpenOptions::new()
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(|e| Error::io(&path, e))?;
        match lock.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                return Err(Error::io(
                    &dir,
                    std::io::Error::new(
                        ErrorKind::WouldBlock,
                        "another run is writing to this folder (its `.lock` is held)",
                    ),
                ));
            }
            Err(std::fs::TryLockError::Error(e)) => return Err(Error::io(&path, e)),
        }
        // The lock file exists either way; prove that new files can be made too.
        let (tmp, f) = create_temp(&dir, "probe").map_err(|e| Error::io(&dir, e))?;
        drop(f);
        std::fs::remove_file(&tmp).map_err(|e| Error::io(&tmp, e))?;
        remove_stale_temporaries(&dir)?;
        Ok(RunFolder { dir, _lock: lock })
    }

    /// Refuses what was put in place of the outputs `names` before any work: a folder, a
    /// FIFO or a device there would fail (or hang) the write at the end of a run; for the
    /// files a run reads back (`read_back`: its log and checkpoint), a link too.
    pub fn check_outputs(&self, names: &[&str], read_back: &[&str]) -> Result<()> {
        for name in names {
            planted(&self.dir.join(name), read_back.contains(name))?;
        }
        Ok(())
    }

    /// The folder.
    pub fn path(&self) -> &Path {
        &self.dir
    }

    /// A file inside it.
    pub fn join(&self, name: impl AsRef<Path>) -> PathBuf {
        self.dir.join(name)
    }
}
