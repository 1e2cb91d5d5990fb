//! Pending VLM jobs on disk, so that work waiting for an unreachable server survives an agent
//! restart.
//!
//! Layout under the configured directory, one folder per job:
//! `<run_id>-<query_id as 8 hex digits>-<cluster_id>/view-<i>.jpg` (the composed JPEGs) and `job.json`
//! (key, query, priority, prompt, the outcomes of views already asked). Every file is written
//! to a temporary name, synced and renamed, and `job.json` last: a folder without `job.json`
//! is an interrupted write and is removed at load. At most `queue_capacity` jobs are held in
//! memory, and the schedule deletes a folder as soon as its job leaves the queue, so the
//! directory holds at most that many jobs too.

use std::fs;
use std::io::Write as _;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::VlmError;
use super::job::{Exchange, JobKey, MAX_VIEW_BYTES, MAX_VIEWS_PER_JOB};

/// Version of `job.json`.
pub const FORMAT_VERSION: u32 = 1;

const META: &str = "job.json";

/// The `job.json` of one pending job.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PersistedJob {
    /// [`FORMAT_VERSION`].
    pub version: u32,
    /// The job's key.
    pub key: JobKey,
    /// The query.
    pub query: String,
    /// The priority.
    pub priority: f64,
    /// The prompt (already resolved from the configuration).
    pub prompt: String,
    /// Admission order, to break priority ties the same way after a restart.
    pub seq: u64,
    /// Number of `view-<i>.jpg` files.
    pub view_count: usize,
    /// Outcomes of the views already asked, by view index.
    pub outcomes: Vec<Option<Exchange>>,
    /// The caller's context of the cluster (absent in jobs written before it existed).
    #[serde(default)]
    pub context: Option<super::job::JobContext>,
}

/// A job read back from disk.
#[derive(Debug)]
pub struct LoadedJob {
    /// Its `job.json`.
    pub meta: PersistedJob,
    /// Its JPEGs, in view order.
    pub views: Vec<Vec<u8>>,
}

/// The directory of pending jobs.
#[derive(Debug, Clone)]
pub struct Store {
    dir: PathBuf,
}

impl Store {
    /// Opens (creating) the directory.
    ///
    /// # Errors
    /// [`VlmError::Persist`] when it cannot be created.
    pub fn open(dir: &Path) -> Result<Self, VlmError> {
        fs::create_dir_all(dir).map_err(|e| persist_error(dir, &e))?;
        Ok(Self { dir: dir.to_path_buf() })
    }

    /// The directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    fn job_dir(&self, key: JobKey) -> PathBuf {
        self.dir.join(folder_name(key))
    }

    /// Writes a job's JPEGs (when `views` is given) and then its `job.json`.
    ///
    /// # Errors
    /// [`VlmError::Persist`] on any I/O failure; the previous `job.json`, if any, stays.
    pub fn write(
        &self,
        meta: &PersistedJob,
        views: Option<&[std::sync::Arc<Vec<u8>>]>,
    ) -> Result<(), VlmError> {
        let dir = self.job_dir(meta.key);
        fs::create_dir_all(&dir).map_err(|e| persist_error(&dir, &e))?;
        if let Some(views) = views {
            for (i, v) in views.iter().enumerate() {
                write_atomic(&dir.join(format!("view-{i}.jpg")), v)?;
            }
        }
        let json = serde_json::to_vec_pretty(meta).map_err(|e| VlmError::Persist(e.to_string()))?;
        write_atomic(&dir.join(META), &json)
    }

    /// Deletes a job's folder (`job.json` first, so a crash half-way leaves an incomplete
    /// folder that the next load removes, not a job that comes back).
    ///
    /// # Errors
    /// [`VlmError::Persist`] when the folder exists but cannot be removed.
    pub fn remove(&self, key: JobKey) -> Result<(), VlmError> {
        let dir = self.job_dir(key);
        match fs::remove_file(dir.join(META)) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(persist_error(&dir, &e)),
        }
        match fs::remove_dir_all(&dir) {
            Ok(()) => Ok(()),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
            Err(e) => Err(persist_error(&dir, &e)),
        }
    }

    /// Reads every complete job; removes incomplete or unreadable folders (each counted in
    /// the returned error count and logged).
    pub fn load_all(&self) -> (Vec<LoadedJob>, u64) {
        let mut jobs = Vec::new();
        let mut errors = 0;
        let entries = match fs::read_dir(&self.dir) {
            Ok(e) => e,
            Err(e) => {
                tracing::warn!(dir = %self.dir.display(), error = %e, "cannot list the VLM job directory");
                return (jobs, 1);
            }
        };
        for entry in entries.flatten() {
            let path = entry.path();
            if !path.is_dir() {
                continue;
            }
            match load_one(&path) {
                Ok(job) => {
                    // A folder of the layout before the query was part of the key: renamed,
                    // so that the schedule finds it again to update and remove it.
                    let want = self.job_dir(job.meta.key);
                    if path != want && !want.exists() && fs::rename(&path, &want).is_err() {
                        tracing::warn!(dir = %path.display(), "cannot rename a persisted VLM job's folder");
                    }
                    jobs.push(job);
                }
                Err(reason) => {
                    errors += 1;
                    tracing::warn!(dir = %path.display(), %reason, "discarding an unreadable persisted VLM job");
                    if let Err(e) = fs::remove_dir_all(&path) {
                        tracing::warn!(dir = %path.display(), error = %e, "cannot remove it");
                    }
                }
            }
        }
        (jobs, errors)
    }
}

fn load_one(dir: &Path) -> Result<LoadedJob, String> {
    let name = dir.file_name().and_then(|n| n.to_str()).unwrap_or_default().to_string();
    let bytes = fs::read(dir.join(META)).map_err(|e| format!("job.json: {e}"))?;
    let mut meta: PersistedJob = serde_json::from_slice(&bytes).map_err(|e| format!("job.json: {e}"))?;
    if meta.version != FORMAT_VERSION {
        return Err(format!("job.json version {} (expected {FORMAT_VERSION})", meta.version));
    }
    // Written before the query was part of the key: `<run>-<cluster>`, no `query_id`.
    let old_layout = meta.key.query_id == 0 && name == format!("{}-{}", meta.key.run_id, meta.key.cluster_id);
    if old_layout {
        meta.key.query_id = super::job::query_id(&meta.query);
    }
    if !old_layout
        && (name != folder_name(meta.key) || meta.key.query_id != super::job::query_id(&meta.query))
    {
        return Err(format!(
            "folder name {name:?} does not match the key {:?} of query {:?}",
            meta.key, meta.query
        ));
    }
    if meta.view_count == 0 || meta.view_count > MAX_VIEWS_PER_JOB || meta.outcomes.len() != meta.view_count {
        return Err(format!("{} views, {} outcomes", meta.view_count, meta.outcomes.len()));
    }
    if !meta.priority.is_finite() {
        return Err("priority is not finite".into());
    }
    let mut views = Vec::with_capacity(meta.view_count);
    for i in 0..meta.view_count {
        let path = dir.join(format!("view-{i}.jpg"));
        let len = fs::metadata(&path).map_err(|e| format!("view-{i}.jpg: {e}"))?.len();
        if len == 0 || len > MAX_VIEW_BYTES as u64 {
            return Err(format!("view-{i}.jpg is {len} bytes"));
        }
        views.push(fs::read(&path).map_err(|e| format!("view-{i}.jpg: {e}"))?);
    }
    Ok(LoadedJob { meta, views })
}

/// A job's folder name.
fn folder_name(key: JobKey) -> String {
    format!("{}-{:08x}-{}", key.run_id, key.query_id, key.cluster_id)
}

/// Writes `bytes` to `path` through a synced temporary file and a rename.
fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), VlmError> {
    let tmp = path.with_extension("tmp");
    let result = (|| {
        let mut f = fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        fs::rename(&tmp, path)
    })();
    result.map_err(|e| {
        let _ = fs::remove_file(&tmp);
        persist_error(path, &e)
    })
}

fn persist_error(path: &Path, e: &std::io::Error) -> VlmError {
    VlmError::Persist(format!("{}: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    fn tmpdir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("vigil-vlm-persist-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&d);
        d
    }

    fn meta(run: u64, cluster: u64, views: usize) -> PersistedJob {
        PersistedJob {
            version: FORMAT_VERSION,
            key: JobKey::new(run, "chair", cluster),
            query: "chair".into(),
            priority: 1.5,
            prompt: "p".into(),
            seq: 3,
            view_count: views,
            outcomes: vec![None; views],
            context: None,
        }
    }

    #[test]
    fn round_trips_and_removes() {
        let d = tmpdir("rt");
        let s = Store::open(&d).unwrap();
        let views = vec![Arc::new(vec![0xff, 0xd8, 1]), Arc::new(vec![0xff, 0xd8, 2])];
        s.write(&meta(7, 9, 2), Some(&views)).unwrap();
        let (jobs, errors) = s.load_all();
        assert_eq!(errors, 0);
        assert_eq!(jobs.len(), 1);
        assert_eq!(jobs[0].meta, meta(7, 9, 2));
        assert_eq!(jobs[0].views, vec![vec![0xff, 0xd8, 1], vec![0xff, 0xd8, 2]]);
        s.remove(JobKey::new(7, "chair", 9)).unwrap();
        assert!(s.load_all().0.is_empty());
        let _ = fs::remove_dir_all(&d);
    }

    #[test]
    fn jobs_of_the_layout_before_the_query_key_load_and_move() {
        let d = tmpdir("old");
        let s = Store::open(&d).unwrap();
        let mut json = serde_json::to_value(meta(7, 9, 1)).unwrap();
        json["key"].as_object_mut().unwrap().remove("query_id");
        fs::create_dir_all(d.join("7-9")).unwrap();
        fs::write(d.join("7-9/view-0.jpg"), [0xff, 0xd8, 1]).unwrap();
        fs::write(d.join("7-9/job.json"), serde_json::to_vec(&json).unwrap()).unwrap();
        let (jobs, errors) = s.load_all();
        assert_eq!((jobs.len(), errors), (1, 0));
        assert_eq!(jobs[0].meta, meta(7, 9, 1), "query_id filled from the query");
        s.remove(JobKey::new(7, "chair", 9)).unwrap();
        assert_eq!(fs::read_dir(&d).unwrap().count(), 0, "the moved folder is the one removed");
        let _ = fs::remove_dir_all(&d);
    }

    #[test]
    fn incomplete_and_corrupt_folders_are_discarded() {
        let d = tmpdir("bad");
        let s = Store::open(&d).unwrap();
        // Views written but no job.json: an interrupted write.
        fs::create_dir_all(d.join("1-1")).unwrap();
        fs::write(d.join("1-1/view-0.jpg"), b"x").unwrap();
        // Corrupt job.json.
        fs::create_dir_all(d.join("1-2")).unwrap();
        fs::write(d.join("1-2/job.json"), b"{not json").unwrap();
        // A missing view file.
        s.write(&meta(1, 3, 2), Some(&[Arc::new(vec![1])])).unwrap();
        let (jobs, errors) = s.load_all();
        assert!(jobs.is_empty());
        assert_eq!(errors, 3);
        assert_eq!(fs::read_dir(&d).unwrap().count(), 0);
        let _ = fs::remove_dir_all(&d);
    }
}
