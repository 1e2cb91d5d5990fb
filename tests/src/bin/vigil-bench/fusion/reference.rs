//! The Open3D side of the `fusion` benchmark: the files handed to
//! `tests/interop/open3d_fusion.py`, the subprocess that runs it, and its answer.
//!
//! Protocol (all in one work folder): per query a raw little-endian float32 xyz file that
//! grows as keyframes are fused (the accumulated back-projected cloud a batch pipeline keeps;
//! a checkpoint is a prefix of it, so nothing is held in this process's memory), per query a
//! float64 xyz file of the final map's clustering positions, and `manifest.json` saying which
//! prefix belongs to which checkpoint. The script writes Open3D's labels for the final
//! positions as int32 files and prints one JSON object on stdout (`{"error": ...}` when
//! Open3D cannot be imported).

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};

pub use crate::pyref::python;

/// The script: `VIGIL_INTEROP_SCRIPT`, else `tests/interop/open3d_fusion.py` of this source tree.
pub fn script() -> PathBuf {
    std::env::var_os("VIGIL_INTEROP_SCRIPT")
        .map_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("interop/open3d_fusion.py"), PathBuf::from)
}

/// A raw cloud file of one query.
#[derive(Debug, Clone, Serialize)]
pub struct RawFile {
    /// Query text.
    pub query: String,
    /// File name in the work folder.
    pub file: String,
    /// numpy dtype of each coordinate.
    pub dtype: &'static str,
}

/// Prefix lengths of the raw files at one checkpoint.
#[derive(Debug, Clone, Serialize)]
pub struct ManifestCheckpoint {
    /// The map size (voxels, summed over queries) this checkpoint stands for.
    pub map_voxels_target: usize,
    /// Points of each raw file (query order) accumulated when the map reached it.
    pub points: Vec<u64>,
}

/// The final positions of one query, to be clustered by Open3D.
#[derive(Debug, Clone, Serialize)]
pub struct AgreementFile {
    /// Query text.
    pub query: String,
    /// float64 xyz positions.
    pub file: String,
    /// numpy dtype of each coordinate.
    pub dtype: &'static str,
    /// Points in it.
    pub count: usize,
    /// Where the script writes Open3D's int32 labels (−1 = noise).
    pub labels_out: String,
}

/// `manifest.json`.
#[derive(Debug, Clone, Serialize)]
pub struct Manifest {
    /// Protocol version.
    pub version: u32,
    /// Voxel edge for `voxel_down_sample`, metres.
    pub voxel_m: f64,
    /// DBSCAN radius, metres.
    pub eps_m: f64,
    /// DBSCAN minimum neighbourhood, the point itself included.
    pub min_points: u32,
    /// Timed repetitions per checkpoint and query (the fastest is reported).
    pub repeats: u32,
    /// Raw clouds, query order.
    pub raw: Vec<RawFile>,
    /// Checkpoints.
    pub checkpoints: Vec<ManifestCheckpoint>,
    /// Final positions, query order.
    pub agreement: Vec<AgreementFile>,
}

/// Writes the growing raw cloud of each query.
pub struct RawWriters {
    files: Vec<BufWriter<File>>,
    /// Points written per query.
    pub points: Vec<u64>,
    /// The manifest entries.
    pub entries: Vec<RawFile>,
}

impl RawWriters {
    /// Creates one file per query in `dir`.
    pub fn create(dir: &Path, queries: &[&str]) -> Result<Self> {
        let mut files = Vec::new();
        let mut entries = Vec::new();
        for (i, q) in queries.iter().enumerate() {
            let file = format!("raw_q{i}.f32");
            let f = File::create(dir.join(&file))
                .with_context(|| format!("creating {}", dir.join(&file).display()))?;
            files.push(BufWriter::with_capacity(1 << 20, f));
            entries.push(RawFile { query: (*q).to_owned(), file, dtype: "<f4" });
        }
        Ok(Self { points: vec![0; files.len()], files, entries })
    }

    /// Appends the points of query `q`.
    pub fn append(&mut self, q: usize, points: &[([f64; 3], f32)]) -> Result<()> {
        let f = self.files.get_mut(q).context("no raw file for this query")?;
        let mut buf = Vec::with_capacity(points.len() * 12);
        for (p, _) in points {
            for c in p {
                buf.extend_from_slice(&(*c as f32).to_le_bytes());
            }
        }
        f.write_all(&buf).context("writing the raw cloud")?;
        self.points[q] += points.len() as u64;
        Ok(())
    }

    /// Flushes and closes every file.
    pub fn finish(self) -> Result<()> {
        for mut f in self.files {
            f.flush().context("flushing the raw cloud")?;
        }
        Ok(())
    }
}

/// Writes float64 xyz positions to `path`.
pub fn write_positions(path: &Path, positions: &[[f64; 3]]) -> Result<()> {
    let mut buf = Vec::with_capacity(positions.len() * 24);
    for p in positions {
        for c in p {
            buf.extend_from_slice(&c.to_le_bytes());
        }
    }
    std::fs::write(path, buf).with_context(|| format!("writing {}", path.display()))
}

/// Reads int32 labels written by the script.
pub fn read_labels(path: &Path, count: usize) -> Result<Vec<i64>> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    if bytes.len() != count * 4 {
        bail!("{} holds {} bytes, expected {} labels", path.display(), bytes.len(), count);
    }
    Ok(bytes.chunks_exact(4).map(|c| i64::from(i32::from_le_bytes([c[0], c[1], c[2], c[3]]))).collect())
}

/// Open3D's figures for one query at one checkpoint.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct QueryTiming {
    /// Raw points given to `voxel_down_sample`.
    pub points: u64,
    /// Points it returned (one per occupied voxel).
    pub downsampled: u64,
    /// `voxel_down_sample`, milliseconds (fastest repetition).
    pub voxel_down_sample_ms: f64,
    /// `cluster_dbscan` on the downsampled cloud, milliseconds (fastest repetition).
    pub cluster_dbscan_ms: f64,
    /// Clusters found.
    pub clusters: u64,
    /// Noise points.
    pub noise: u64,
}

/// Open3D's figures at one checkpoint.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CheckpointTiming {
    /// The checkpoint.
    pub map_voxels_target: usize,
    /// Per query, query order.
    pub queries: Vec<QueryTiming>,
    /// Sum over queries of downsampling + clustering: what a batch pipeline pays per update.
    pub total_ms: f64,
}

/// Open3D's clustering of one query's final positions.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct AgreementResult {
    /// Query text.
    pub query: String,
    /// Points clustered.
    pub count: u64,
    /// `cluster_dbscan` on them, milliseconds.
    pub cluster_dbscan_ms: f64,
    /// Clusters found.
    pub clusters: u64,
    /// Noise points.
    pub noise: u64,
}

/// What the script prints.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ScriptOutput {
    /// `open3d.__version__`.
    pub open3d_version: String,
    /// `numpy.__version__`.
    pub numpy_version: String,
    /// `sys.version`.
    pub python_version: String,
    /// CPUs visible to the script (Open3D's OpenMP loops use them all unless
    /// `OMP_NUM_THREADS` says otherwise).
    pub cpus: u64,
    /// `OMP_NUM_THREADS` as set, if at all.
    pub omp_num_threads: Option<String>,
    /// Result of the script's semantic check: a point with exactly `min_points − 1`
    /// neighbours within eps is core, i.e. `min_points` counts the point itself.
    pub min_points_counts_self: bool,
    /// Per checkpoint.
    pub checkpoints: Vec<CheckpointTiming>,
    /// Per query.
    pub agreement: Vec<AgreementResult>,
    /// How the timings were taken.
    pub timing: String,
}

/// Runs the script on `manifest` (in `dir`), waiting at most `timeout`. Any failure — no
/// interpreter, no Open3D, a crash, garbage on stdout — is an error saying which.
pub fn run_script(dir: &Path, timeout: Duration) -> Result<ScriptOutput> {
    let script = script();
    if !script.is_file() {
        bail!("the interop script {} is missing", script.display());
    }
    crate::pyref::run_json(&script, &dir.join("manifest.json"), timeout, "open3d")
}

/// A scratch folder removed on drop (unless kept).
pub struct WorkDir {
    /// Its path.
    pub path: PathBuf,
    /// Leave it in place.
    pub keep: bool,
}

impl WorkDir {
    /// Creates `parent/vigil-bench-fusion-<pid>`.
    pub fn create(parent: &Path, keep: bool) -> Result<Self> {
        let path = parent.join(format!("vigil-bench-fusion-{}", std::process::id()));
        if path.exists() {
            std::fs::remove_dir_all(&path).with_context(|| format!("clearing {}", path.display()))?;
        }
        std::fs::create_dir_all(&path).with_context(|| format!("creating {}", path.display()))?;
        Ok(Self { path, keep })
    }
}

impl Drop for WorkDir {
    fn drop(&mut self) {
        if self.keep {
            eprintln!("fusion: work files kept in {}", self.path.display());
        } else {
            let _ = std::fs::remove_dir_all(&self.path);
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;

    #[test]
    fn files_round_trip_and_sizes_are_checked() {
        let work = WorkDir::create(&std::env::temp_dir(), false).unwrap();
        let mut raw = RawWriters::create(&work.path, &["a", "b"]).unwrap();
        raw.append(1, &[([1.0, 2.0, 3.0], 0.9), ([4.0, 5.0, 6.5], 0.6)]).unwrap();
        assert_eq!(raw.points, vec![0, 2]);
        assert!(raw.append(2, &[]).is_err(), "no third query");
        raw.finish().unwrap();
        let bytes = std::fs::read(work.path.join("raw_q1.f32")).unwrap();
        let xyz: Vec<f32> =
            bytes.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        assert_eq!(xyz, vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.5]);
        write_positions(&work.path.join("p.f64"), &[[0.5, -1.25, 3.0]]).unwrap();
        assert_eq!(std::fs::read(work.path.join("p.f64")).unwrap().len(), 24);
        let labels: Vec<u8> = [-1i32, 0, 7].iter().flat_map(|l| l.to_le_bytes()).collect();
        std::fs::write(work.path.join("l.i32"), labels).unwrap();
        assert_eq!(read_labels(&work.path.join("l.i32"), 3).unwrap(), vec![-1, 0, 7]);
        assert!(read_labels(&work.path.join("l.i32"), 4).is_err());
        let path = work.path.clone();
        drop(work);
        assert!(!path.exists(), "the work folder is removed");
    }
}
