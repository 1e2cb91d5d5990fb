//! The recorder's own thread: it drains the queue, encodes and writes each item into the run's
//! file, rotates parts, enforces the disk budget, and pauses and resumes when the disk fills.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use tracing::{error, info, warn};

use super::{Control, Entry, Inner, RESUME_EVERY, RESUME_FREE_BYTES, now_ns};
use crate::record::channels::ChannelEncoder;
use crate::record::config::RecordConfig;
use crate::record::file::{FileOptions, RunFile, dir_usage};
use crate::record::item::{RecordItem, RunInfo};

/// Bytes free to an unprivileged writer on the file system holding `dir`; `None` when it
/// cannot be asked.
fn free_bytes(dir: &std::path::Path) -> Option<u64> {
    use std::os::unix::ffi::OsStrExt;
    let c = std::ffi::CString::new(dir.as_os_str().as_bytes()).ok()?;
    // SAFETY: `c` is a valid NUL-terminated path and `st` a plain C struct statvfs fills.
    let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
    let rc = unsafe { libc::statvfs(c.as_ptr(), &mut st) };
    (rc == 0).then(|| st.f_bavail as u64 * st.f_frsize as u64)
}

pub(super) struct Worker {
    cfg: RecordConfig,
    inner: Arc<Inner>,
    encoder: ChannelEncoder,
    opts: FileOptions,
    file: Option<RunFile>,
    run: Option<(Box<RunInfo>, u64, u32)>,
    /// Since when the open file's run has been stopped (post-run items only).
    closing: Option<Instant>,
    dir_base: u64,
    last_flush: Instant,
    error_logs: u64,
    /// Since when recording is paused by a failed write (see the recorder's module docs).
    paused: Option<Instant>,
    /// When a paused recorder last checked whether it can go on.
    last_resume_try: Instant,
}

impl Worker {
    pub(super) fn new(cfg: RecordConfig, inner: Arc<Inner>) -> Self {
        let opts = FileOptions {
            dir: PathBuf::from(&cfg.dir),
            chunk_bytes: cfg.chunk_bytes,
            zstd_level: cfg.zstd_level,
        };
        Self {
            encoder: ChannelEncoder::new(cfg.jpeg_quality, cfg.depth_decimation)
                .with_mask_floor(cfg.mask_floor),
            cfg,
            inner,
            opts,
            file: None,
            run: None,
            closing: None,
            dir_base: 0,
            last_flush: Instant::now(),
            error_logs: 0,
            paused: None,
            last_resume_try: Instant::now(),
        }
    }

    fn flush_every(&self) -> Duration {
        Duration::from_millis(self.cfg.flush_interval_ms)
    }

    pub(super) fn run(mut self) {
        // Lower this thread only (on Linux a thread id is a valid PRIO_PROCESS target).
        // SAFETY: gettid and setpriority take and return plain integers.
        let rc = unsafe {
            libc::setpriority(libc::PRIO_PROCESS, libc::gettid() as libc::id_t, self.cfg.thread_nice)
        };
        if rc != 0 {
            warn!(nice = self.cfg.thread_nice, "recorder thread priority not lowered");
        }
        loop {
            if self.paused.is_some() && self.last_resume_try.elapsed() >= RESUME_EVERY {
                self.try_resume();
            }
            let entry = {
                let mut s = self.inner.lock();
                loop {
                    // Paused with a run to write: hold the items (the queue's bound decides
                    // what is kept) unless a control entry waits behind them.
                    if self.paused.is_some()
                        && self.run.is_some()
                        && !s.queue.iter().any(|e| matches!(e, Entry::Control(_)))
                    {
                        let wait = RESUME_EVERY.saturating_sub(self.last_resume_try.elapsed());
                        if wait.is_zero() {
                            break None;
                        }
                        s = self.inner.wake.wait_timeout(s, wait).map_or_else(|e| e.into_inner().0, |r| r.0);
                        continue;
                    }
                    if let Some(e) = s.queue.pop_front() {
                        if let Entry::Item { bytes, .. } = &e {
                            s.queued_items -= 1;
                            s.queued_bytes -= bytes;
                        }
                        break Some(e);
                    }
                    let wait = self.flush_every().saturating_sub(self.last_flush.elapsed());
                    if wait.is_zero() {
                        break None;
                    }
                    s = self.inner.wake.wait_timeout(s, wait).map_or_else(|e| e.into_inner().0, |r| r.0);
                }
            };
            match entry {
                Some(Entry::Control(Control::Shutdown)) => {
                    self.close();
                    return;
                }
                Some(Entry::Control(Control::StartRun(info))) => self.open(info),
                Some(Entry::Control(Control::StopRun)) => {
                    // Paused: the run's post-run items are held for the grace, too.
                    if self.file.is_some() || self.paused.is_some() {
                        self.closing = Some(Instant::now());
                    } else {
                        self.run = None;
                    }
                }
                Some(Entry::Control(Control::FinishRun)) => self.finish_stopped(),
                Some(Entry::Item { stamp_ns, item, .. }) => self.write(&item, stamp_ns),
                None => {}
            }
            if self.closing.is_some_and(|t| t.elapsed().as_secs_f64() >= self.cfg.post_run_grace_s) {
                info!(grace_s = self.cfg.post_run_grace_s, "post-run grace over: run log finished");
                self.finish_stopped();
            }
            if self.last_flush.elapsed() >= self.flush_every() {
                self.flush();
            }
        }
    }

    /// Finishes the file of a stopped run (nothing when the run is still going).
    fn finish_stopped(&mut self) {
        if self.closing.is_some() || self.file.is_none() {
            self.close();
            self.run = None;
        }
    }

    fn file_error(&mut self, what: &str, e: &dyn std::fmt::Display) {
        self.error_logs += 1;
        self.inner.lock().stats.file_errors += 1;
        if self.error_logs.is_power_of_two() {
            error!(count = self.error_logs, "recording: {what}: {e}");
        }
    }

    /// A write, flush or open failed: end the part and hold the queue until the disk has room.
    fn pause(&mut self) {
        self.close();
        if self.paused.is_none() {
            self.paused = Some(Instant::now());
            warn!(dir = %self.opts.dir.display(), "recording paused: the disk refused a write; holding the queue until there is room");
            let mut s = self.inner.lock();
            s.stats.pauses += 1;
            s.stats.paused_s = Some(0.0);
        }
        self.last_resume_try = Instant::now();
    }

    /// A paused recorder goes on in the run's next part once the disk has room.
    fn try_resume(&mut self) {
        self.last_resume_try = Instant::now();
        let Some(since) = self.paused else { return };
        self.inner.lock().stats.paused_s = Some(since.elapsed().as_secs_f64());
        if self.run.is_none() {
            return;
        }
        let need = RESUME_FREE_BYTES + self.cfg.chunk_bytes;
        if free_bytes(&self.opts.dir).is_some_and(|free| free < need) {
            return;
        }
        if let Some((_, _, part)) = self.run.as_mut() {
            *part += 1;
        }
        // A failed open keeps the recorder paused (`pause` counts a pause only once).
        self.open_part();
        if self.file.is_some() {
            self.paused = None;
            info!(paused_s = since.elapsed().as_secs_f64(), "recording resumed in a new part");
            let mut s = self.inner.lock();
            s.stats.resumes += 1;
            s.stats.paused_s = None;
        }
    }

    fn open(&mut self, info: Box<RunInfo>) {
        self.close();
        self.closing = None;
        if self.paused.take().is_some() {
            self.inner.lock().stats.paused_s = None;
        }
        let started = now_ns() / 1_000_000_000;
        self.run = Some((info, started, 0));
        self.open_part();
    }

    fn open_part(&mut self) {
        let Some((info, started, part)) = &self.run else { return };
        self.dir_base = dir_usage(&self.opts.dir);
        match RunFile::create(&self.opts, info, *started, *part) {
            Ok(f) => {
                info!(file = %f.path().display(), run = %info.run.name, part, "recording started");
                let mut s = self.inner.lock();
                s.stats.files_opened += 1;
                s.stats.current_file = Some(f.path().to_path_buf());
                s.stats.current_file_bytes = f.bytes();
                s.stats.dir_bytes = self.dir_base + f.bytes();
                drop(s);
                self.file = Some(f);
                self.last_flush = Instant::now();
            }
            Err(e) => {
                // `create` removes a file it could not start: the part's number stays unused.
                if !RunFile::path_of(&self.opts, info, *started, *part).exists() {
                    self.inner.lock().stats.parts_without_file += 1;
                }
                self.file_error("cannot open the run file", &e);
                self.pause();
            }
        }
    }

    fn close(&mut self) {
        let Some(f) = self.file.take() else { return };
        let path = f.path().to_path_buf();
        match f.finish() {
            Ok(path) => {
                let size = std::fs::metadata(&path).map_or(0, |m| m.len());
                info!(file = %path.display(), bytes = size, "recording finished");
                self.inner.lock().stats.files_finished += 1;
            }
            Err(e) => {
                self.file_error("cannot finish the run file", &e);
                // A part the disk took not even the MCAP magic of (full from its start: the
                // recorder was behind when the disk filled) is no log: remove it rather than
                // leave a file every reader refuses. A part cut later keeps what it holds.
                let magic = mcap::MAGIC.len() as u64;
                if std::fs::metadata(&path).is_ok_and(|m| m.len() < magic)
                    && std::fs::remove_file(&path).is_ok()
                {
                    info!(file = %path.display(), "run file the disk took nothing of removed");
                    self.inner.lock().stats.parts_without_file += 1;
                }
            }
        }
        let mut s = self.inner.lock();
        s.stats.current_file = None;
        s.stats.current_file_bytes = 0;
        s.stats.dir_bytes = dir_usage(&self.opts.dir);
    }

    fn flush(&mut self) {
        self.last_flush = Instant::now();
        let Some(f) = self.file.as_mut() else { return };
        if !f.dirty {
            return;
        }
        let r = f.flush();
        let bytes = f.bytes();
        match r {
            Ok(()) => {
                let mut s = self.inner.lock();
                s.stats.flushes += 1;
                s.stats.current_file_bytes = bytes;
                s.stats.dir_bytes = self.dir_base + bytes;
            }
            Err(e) => {
                self.file_error("flush failed; the part is closed", &e);
                self.pause();
            }
        }
    }

    fn write(&mut self, item: &RecordItem, stamp_ns: u64) {
        let kind = item.kind();
        let post_run = matches!(
            item,
            RecordItem::Verdict(_)
                | RecordItem::Clusters(_)
                | RecordItem::EvidenceImage(_)
                | RecordItem::VlmExchange(_)
                | RecordItem::Status(_)
                | RecordItem::Log(_)
        );
        if self.file.is_none() && self.paused.is_some() {
            self.inner.lock().stats.kinds.entry(kind).or_default().dropped_unwritable += 1;
            return;
        }
        if self.file.is_none() || (self.closing.is_some() && !post_run) {
            self.inner.lock().stats.kinds.entry(kind).or_default().dropped_no_run += 1;
            return;
        }
        let msgs = match self.encoder.encode(item, stamp_ns) {
            Ok(m) => m,
            Err(e) => {
                self.inner.lock().stats.kinds.entry(kind).or_default().encode_errors += 1;
                warn!(kind, "record item not encoded: {e}");
                return;
            }
        };
        let budget = self.cfg.dir_budget_bytes;
        let image_limit = budget - self.cfg.metadata_reserve_bytes;
        let mut wrote_any = false;
        let mut failed = None;
        for m in &msgs {
            let Some(f) = self.file.as_mut() else { break };
            let used = self.dir_base + f.bytes();
            let refused = used >= budget || (m.bulky && used >= image_limit);
            if refused {
                let mut s = self.inner.lock();
                s.stats.images_stopped = used >= image_limit;
                s.stats.all_stopped = used >= budget;
                s.stats.channels.entry(m.topic.clone()).or_default().dropped_budget += 1;
                continue;
            }
            match f.write(m, stamp_ns, stamp_ns) {
                Ok(()) => {
                    wrote_any = true;
                    let mut s = self.inner.lock();
                    let c = s.stats.channels.entry(m.topic.clone()).or_default();
                    c.messages += 1;
                    c.bytes += m.data.len() as u64;
                }
                Err(e) => {
                    failed = Some(e);
                    break;
                }
            }
        }
        if wrote_any {
            self.inner.lock().stats.kinds.entry(kind).or_default().written += 1;
        }
        if let Some(e) = failed {
            self.file_error("write failed; the part is closed", &e);
            // The file may still be finishable; whatever was flushed stays readable.
            self.pause();
            return;
        }
        let size = self.file.as_ref().map_or(0, RunFile::bytes);
        if size >= self.cfg.max_file_bytes
            && let Some((_, _, part)) = self.run.as_mut()
        {
            *part += 1;
            self.close();
            self.inner.lock().stats.rotations += 1;
            self.open_part();
        }
    }
}
