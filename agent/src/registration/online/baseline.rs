//! The baseline's side of online registration: its archived keyframes prepared for the index,
//! the vocabulary trained on them and saved beside them, and the relocalisation index built.

use std::path::{Path, PathBuf};

use tracing::warn;

use super::OnlineError;
use crate::archive::{ArchivedRun, vocabulary_path};
use crate::registration::RegistrationConfig;
use crate::registration::index::{FrameImage, PreparedKeyframe, RegistrationIndex};
use crate::registration::vocab::Vocabulary;

/// Prepares every archived keyframe of a baseline (decoded one at a time: only features are
/// kept), evenly thinned to `cfg.max_keyframes`. Unreadable keyframes are skipped and counted.
fn prepare_archived(
    run: &ArchivedRun,
    cfg: &RegistrationConfig,
) -> Result<(Vec<PreparedKeyframe>, u64), OnlineError> {
    let n = run.records.len();
    let step = n.div_ceil(cfg.max_keyframes.max(1)).max(1);
    let mut out = Vec::with_capacity(n / step + 1);
    let mut skipped = 0u64;
    for (i, r) in run.records.iter().enumerate().step_by(step) {
        let kf = match run.load(r.index) {
            Ok(k) => k,
            Err(e) => {
                skipped += 1;
                warn!(keyframe = r.index, "registration: baseline keyframe unreadable, skipped: {e}");
                continue;
            }
        };
        let img = FrameImage {
            camera: r.camera(),
            color: &kf.color,
            depth: Some(&kf.depth),
            depth_m_per_unit: r.depth_m_per_unit,
        };
        match RegistrationIndex::prepare_keyframe(i, &img, &r.pose(), cfg) {
            Ok(p) => out.push(p),
            Err(e) => {
                skipped += 1;
                warn!(keyframe = r.index, "registration: baseline keyframe not indexed: {e}");
            }
        }
    }
    if out.is_empty() {
        return Err(OnlineError::Empty);
    }
    Ok((out, skipped))
}

/// Trains the vocabulary tree on a baseline's archived keyframes and saves it beside them.
/// Returns the file and the number of keyframes it was trained on.
/// The file counts against the archive's disk budget (`budget_bytes`, `archive.max_bytes`):
/// when it does not fit it is not written ([`OnlineError::Budget`]); an unregistered patrol
/// then trains its own vocabulary when it starts.
pub fn train_and_save_vocabulary(
    data_dir: &Path,
    site: &str,
    baseline: &str,
    cfg: &RegistrationConfig,
    budget_bytes: u64,
) -> Result<(PathBuf, usize), OnlineError> {
    let run = ArchivedRun::open(data_dir, site, baseline)?;
    let (prepared, _) = prepare_archived(&run, cfg)?;
    let vocabulary = RegistrationIndex::train_vocabulary(&prepared, cfg)?;
    let path = vocabulary_path(data_dir, site, baseline);
    let bytes = vocabulary.encode(&path)?;
    let used = crate::archive::archive_bytes(data_dir);
    let need = bytes.len() as u64;
    if used.saturating_add(need) > budget_bytes {
        return Err(OnlineError::Budget { need, used, budget: budget_bytes });
    }
    Vocabulary::write(&path, &bytes)?;
    Ok((path, prepared.len()))
}

/// Builds the relocalisation index of a baseline from its archive, with its saved vocabulary
/// when there is one. Returns the index and whether the vocabulary was loaded (not trained).
pub fn load_index(
    data_dir: &Path,
    site: &str,
    baseline: &str,
    cfg: &RegistrationConfig,
) -> Result<(RegistrationIndex, bool), OnlineError> {
    let run = ArchivedRun::open(data_dir, site, baseline)?;
    let (prepared, skipped) = prepare_archived(&run, cfg)?;
    let path = vocabulary_path(data_dir, site, baseline);
    let vocabulary = match Vocabulary::load(&path) {
        Ok(v) => Some(v),
        Err(e) => {
            warn!(path = %path.display(), "registration: no usable saved vocabulary ({e}); training one on the baseline now");
            None
        }
    };
    let loaded = vocabulary.is_some();
    let index = RegistrationIndex::from_prepared(prepared, vocabulary, cfg)?;
    if skipped > 0 {
        warn!(skipped, "registration: baseline keyframes skipped");
    }
    Ok((index, loaded))
}
