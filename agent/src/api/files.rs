//! Files the API serves: run logs and evidence images. A requested name is looked up in the
//! folder's listing (plain files with the expected suffix, names of safe characters only) and
//! the listed entry's path is opened — a name from a request is never joined into a path.
//! Also: HTTP Range parsing, the bounded SHA-256 cache, free space, and the streaming body.

use std::collections::VecDeque;
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::pin::Pin;
use std::sync::Mutex;
use std::task::{Context, Poll};
use std::time::UNIX_EPOCH;

use bytes::Bytes;
use hyper::body::{Body, Frame};

use super::model::LogEntry;

/// MCAP files end with this magic once finished.
const MCAP_MAGIC: &[u8] = b"\x89MCAP0\r\n";

/// Characters a served file name may have (what the recorder and the change worker write).
pub fn safe_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= 255
        && !name.starts_with('.')
        && name.bytes().all(|b| b.is_ascii_alphanumeric() || b"-_.".contains(&b))
}

/// A listed file: its entry and where it is.
#[derive(Debug, Clone)]
pub struct Listed {
    /// File name.
    pub name: String,
    /// Full path (from the directory listing).
    pub path: PathBuf,
    /// Size, bytes.
    pub bytes: u64,
    /// Modification time, nanoseconds since the epoch (cache key).
    pub mtime_ns: u128,
}

/// Plain files of `dir` whose safe names end in `suffix` (and start with `prefix`), by name.
pub fn list(dir: &Path, prefix: &str, suffix: &str) -> Vec<Listed> {
    let Ok(rd) = std::fs::read_dir(dir) else { return Vec::new() };
    let mut out: Vec<Listed> = rd
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().into_string().ok()?;
            if !safe_name(&name) || !name.starts_with(prefix) || !name.ends_with(suffix) {
                return None;
            }
            // symlink_metadata: a link planted in the folder is not followed.
            let m = std::fs::symlink_metadata(e.path()).ok()?;
            if !m.file_type().is_file() {
                return None;
            }
            let mtime_ns = m.modified().ok()?.duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos());
            Some(Listed { name, path: e.path(), bytes: m.len(), mtime_ns })
        })
        .collect();
    out.sort_by(|a, b| a.name.cmp(&b.name));
    out
}

/// Whether the file ends with the MCAP end magic.
pub fn mcap_finished(path: &Path) -> bool {
    let Ok(mut f) = File::open(path) else { return false };
    let mut tail = [0u8; 8];
    f.seek(SeekFrom::End(-8)).is_ok() && f.read_exact(&mut tail).is_ok() && tail == MCAP_MAGIC
}

/// The log listing with its flags.
pub fn log_entries(dir: &Path, writing: Option<&Path>) -> Vec<(LogEntry, Listed)> {
    list(dir, "", ".mcap")
        .into_iter()
        .map(|l| {
            let is_writing = writing.is_some_and(|w| w.file_name() == Some(std::ffi::OsStr::new(&l.name)));
            let entry = LogEntry {
                name: l.name.clone(),
                bytes: l.bytes,
                modified_unix_s: (l.mtime_ns / 1_000_000_000) as u64,
                writing: is_writing,
                finished: !is_writing && mcap_finished(&l.path),
            };
            (entry, l)
        })
        .collect()
}

/// A single byte range to serve.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Range {
    /// The whole file (no or an ignorable Range header).
    Full,
    /// Bytes `start..=end`.
    Part {
        /// First byte.
        start: u64,
        /// Last byte (inclusive).
        end: u64,
    },
    /// Cannot be satisfied (416).
    Unsatisfiable,
}

/// Parses a `Range` header for a file of `len` bytes. Malformed headers and several ranges
/// are ignored (the whole file is served, as RFC 9110 allows).
pub fn parse_range(header: Option<&str>, len: u64) -> Range {
    let Some(h) = header else { return Range::Full };
    let Some(spec) = h.trim().strip_prefix("bytes=") else { return Range::Full };
    if spec.contains(',') {
        return Range::Full;
    }
    let Some((a, b)) = spec.trim().split_once('-') else { return Range::Full };
    let (a, b) = (a.trim(), b.trim());
    if a.is_empty() {
        // Suffix range: the last n bytes.
        let Ok(n) = b.parse::<u64>() else { return Range::Full };
        if n == 0 || len == 0 {
            return Range::Unsatisfiable;
        }
        return Range::Part { start: len.saturating_sub(n), end: len - 1 };
    }
    let Ok(start) = a.parse::<u64>() else { return Range::Full };
    let end = if b.is_empty() {
        len.saturating_sub(1)
    } else {
        match b.parse::<u64>() {
            Ok(e) if e >= start => e.min(len.saturating_sub(1)),
            _ => return Range::Full,
        }
    };
    if start >= len {
        return Range::Unsatisfiable;
    }
    Range::Part { start, end }
}

/// SHA-256 of a file, hex.
pub fn sha256_file(path: &Path) -> std::io::Result<String> {
    let mut f = File::open(path)?;
    let mut ctx = ring::digest::Context::new(&ring::digest::SHA256);
    let mut buf = vec![0u8; 256 * 1024];
    loop {
        let n = f.read(&mut buf)?;
        if n == 0 {
            break;
        }
        ctx.update(&buf[..n]);
    }
    Ok(hex(ctx.finish().as_ref()))
}

/// Lower-case hex.
pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// One version of a file: name, size, modification time (ns).
type FileVersion = (String, u64, u128);

/// Checksums of recently served files, keyed by (name, size, mtime); oldest forgotten first.
pub struct ShaCache {
    entries: Mutex<VecDeque<(FileVersion, String)>>,
    capacity: usize,
}

impl ShaCache {
    /// Empty cache of at most `capacity` entries.
    pub fn new(capacity: usize) -> Self {
        Self { entries: Mutex::new(VecDeque::new()), capacity: capacity.max(1) }
    }

    /// The cached checksum of this version of the file.
    pub fn get(&self, l: &Listed) -> Option<String> {
        let e = self.entries.lock().unwrap_or_else(|e| e.into_inner());
        e.iter().find(|(k, _)| k.0 == l.name && k.1 == l.bytes && k.2 == l.mtime_ns).map(|(_, v)| v.clone())
    }

    /// Remembers a checksum (replacing older versions of the same file).
    pub fn put(&self, l: &Listed, sha: String) {
        let mut e = self.entries.lock().unwrap_or_else(|e| e.into_inner());
        e.retain(|(k, _)| k.0 != l.name);
        if e.len() >= self.capacity {
            e.pop_front();
        }
        e.push_back(((l.name.clone(), l.bytes, l.mtime_ns), sha));
    }
}

/// Free bytes of the file system holding `path` — or, before it is created, its nearest
/// existing ancestor (`None` when it cannot be asked).
pub fn fs_free_bytes(path: &Path) -> Option<u64> {
    use std::os::unix::ffi::OsStrExt;
    let existing = path.ancestors().find(|p| p.exists())?;
    let c = std::ffi::CString::new(existing.as_os_str().as_bytes()).ok()?;
    // SAFETY: statvfs(3) fills the struct we own from a NUL-terminated path.
    let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
    let rc = unsafe { libc::statvfs(c.as_ptr(), &mut st) };
    (rc == 0).then(|| st.f_bavail as u64 * st.f_frsize as u64)
}

/// A response body fed by a reader thread through a bounded channel.
pub struct ChannelBody {
    rx: tokio::sync::mpsc::Receiver<std::io::Result<Bytes>>,
}

impl Body for ChannelBody {
    type Data = Bytes;
    type Error = std::io::Error;

    fn poll_frame(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Bytes>, Self::Error>>> {
        match self.rx.poll_recv(cx) {
            Poll::Ready(Some(Ok(b))) => Poll::Ready(Some(Ok(Frame::data(b)))),
            Poll::Ready(Some(Err(e))) => Poll::Ready(Some(Err(e))),
            Poll::Ready(None) => Poll::Ready(None),
            Poll::Pending => Poll::Pending,
        }
    }
}

/// Streams `len` bytes of `path` from `start` on a blocking thread, 64 KiB at a time, at most
/// four chunks ahead of the client. `served` counts the bytes handed over.
pub fn stream_file(
    path: PathBuf,
    start: u64,
    len: u64,
    served: std::sync::Arc<std::sync::atomic::AtomicU64>,
) -> ChannelBody {
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    tokio::task::spawn_blocking(move || {
        let send = |r| tx.blocking_send(r).is_ok();
        let mut f = match File::open(&path).and_then(|mut f| f.seek(SeekFrom::Start(start)).map(|_| f)) {
            Ok(f) => f,
            Err(e) => {
                send(Err(e));
                return;
            }
        };
        let mut left = len;
        while left > 0 {
            let mut buf = vec![0u8; left.min(64 * 1024) as usize];
            match f.read(&mut buf) {
                Ok(0) => {
                    // The file shrank under us: end the body short, the client sees it.
                    send(Err(std::io::Error::new(std::io::ErrorKind::UnexpectedEof, "file shrank")));
                    return;
                }
                Ok(n) => {
                    buf.truncate(n);
                    left -= n as u64;
                    served.fetch_add(n as u64, std::sync::atomic::Ordering::Relaxed);
                    if !send(Ok(Bytes::from(buf))) {
                        return; // client gone
                    }
                }
                Err(e) => {
                    send(Err(e));
                    return;
                }
            }
        }
    });
    ChannelBody { rx }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges() {
        assert_eq!(parse_range(None, 100), Range::Full);
        assert_eq!(parse_range(Some("bytes=0-9"), 100), Range::Part { start: 0, end: 9 });
        assert_eq!(parse_range(Some("bytes=90-"), 100), Range::Part { start: 90, end: 99 });
        assert_eq!(parse_range(Some("bytes=90-500"), 100), Range::Part { start: 90, end: 99 });
        assert_eq!(parse_range(Some("bytes=-10"), 100), Range::Part { start: 90, end: 99 });
        assert_eq!(parse_range(Some("bytes=-1000"), 100), Range::Part { start: 0, end: 99 });
        assert_eq!(parse_range(Some("bytes=100-"), 100), Range::Unsatisfiable);
        assert_eq!(parse_range(Some("bytes=0-"), 0), Range::Unsatisfiable);
        assert_eq!(parse_range(Some("bytes=5-1"), 100), Range::Full);
        assert_eq!(parse_range(Some("bytes=0-1,5-6"), 100), Range::Full);
        assert_eq!(parse_range(Some("items=0-1"), 100), Range::Full);
        assert_eq!(parse_range(Some("bytes=x-1"), 100), Range::Full);
    }

    #[test]
    fn names_and_listing() {
        for bad in ["", ".", "..", "../x.mcap", "a/b.mcap", ".hidden.mcap", "a b.mcap", "a\0.mcap"] {
            assert!(!safe_name(bad), "{bad:?}");
        }
        assert!(safe_name("office-patrol-17-1700000000.mcap"));
        let dir = std::env::temp_dir().join(format!("vigil-api-files-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("sub.mcap")).unwrap();
        std::fs::write(dir.join("b.mcap"), b"x").unwrap();
        let mut finished = b"\x89MCAP0\r\n".to_vec();
        finished.extend_from_slice(b"body\x89MCAP0\r\n");
        std::fs::write(dir.join("a.mcap"), &finished).unwrap();
        std::fs::write(dir.join("c.txt"), b"x").unwrap();
        std::os::unix::fs::symlink("/etc/passwd", dir.join("link.mcap")).unwrap();
        let names: Vec<_> = list(&dir, "", ".mcap").into_iter().map(|l| l.name).collect();
        assert_eq!(names, ["a.mcap", "b.mcap"], "no folders, links or other suffixes");
        let entries = log_entries(&dir, Some(&dir.join("b.mcap")));
        assert!(entries[0].0.finished && !entries[0].0.writing);
        assert!(!entries[1].0.finished && entries[1].0.writing);
        let sha = sha256_file(&dir.join("b.mcap")).unwrap();
        assert_eq!(sha, "2d711642b726b04401627ca9fbac32f5c8530fb1903cc4db02258717921a4881");
        let cache = ShaCache::new(1);
        let l = &entries[1].1;
        assert_eq!(cache.get(l), None);
        cache.put(l, sha.clone());
        assert_eq!(cache.get(l), Some(sha));
        cache.put(&entries[0].1, "y".into());
        assert_eq!(cache.get(l), None, "bounded: the oldest is forgotten");
        assert!(fs_free_bytes(&dir).is_some());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
