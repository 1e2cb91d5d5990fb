//! `vigil-bench change`: the paper's evaluation (§5, Table 1, Figure 5) on the synthetic world.
//!
//! Per environment (home, presentation space, office): the baseline run and every change run
//! go through the agent's own pipeline in-process ([`pipeline`]); every cluster that passes the
//! hypothesis filter is assessed by the change filter and labelled from the ground truth by
//! the one rule the demo and the report use too (`agent::report::truth`): *changed* when its
//! centroid lies on an object added since the baseline (box grown by 5 cm); objects removed
//! leave no pixels, hence no changed cluster; objects moved slightly, furniture shifted, people
//! and posters are *unchanged*. A changed cluster's localisation is the 3D IoU of its box with
//! its object's (`median_changed_box_iou`).
//!
//! Figures: Table 1 (unchanged/changed clusters per query per environment), and per
//! environment **the agent's decisions at its operating point** (`agent::verdicts::decide`, the
//! function the mission uses, without a VLM: sensitivity, specificity, their HM, false flags),
//! then the ROC of the local change likelihood (prefilter + photometric; clusters with
//! no baseline view score 0.5 and are counted as unverified), its AUC, the best harmonic mean
//! of specificity and sensitivity, specificity at sensitivity 0.9 and 1.0, VLM calls needed
//! without and with the prefilter (views of every cluster, versus views of the clusters the
//! prefilter is not confident about), the sensitivity lost by trusting the prefilter (changed
//! clusters it confidently called unchanged), and wall time. ROC curves are written as PNG.
//!
//! Seeds: parameters were tuned on world seed 1 (the world's default, used by the demo and
//! tests); the figures are reported for `--seed` (default 7), never used while tuning; the
//! matrix (`--matrix`, [`CELLS`]) reports seeds 11–13 and refuses 1–3. Lighting-only runs
//! (`--lighting-runs`, nothing moved) count the false changes the light alone causes.

mod matrix;
mod pipeline;

use std::path::PathBuf;
use std::time::Instant;

use agent::change::ChangeConfig;
use anyhow::{Context, Result};
use clap::Args;
use sensors::world::Environment;
use serde_json::{Map, Value, json};

use crate::host::Host;
use matrix::run_matrix;
use pipeline::{Case, Conditions, EnvResult, evaluate_env, paper_queries};
use sensors::world::{DepthSensor, LightModel, Route};

/// Arguments of `vigil-bench change`.
#[derive(Debug, Args)]
pub struct ChangeArgs {
    /// Print one JSON object instead of tables.
    #[arg(long)]
    json: bool,
    /// World seed (parameters were tuned on seed 1; report on others).
    #[arg(long, default_value_t = 7)]
    seed: u64,
    /// Change runs per environment.
    #[arg(long, default_value_t = 3)]
    change_runs: u32,
    /// Environments (default: all three).
    #[arg(long, value_delimiter = ',')]
    env: Vec<Environment>,
    /// Where the ROC curves (PNG) and the per-cluster table (JSON) go.
    #[arg(long, default_value = "target/bench-change")]
    out: PathBuf,
    /// Keep the run archives written under `<out>/archive`.
    #[arg(long)]
    keep_archive: bool,
    /// Run the evaluation matrix (cells × environments × `--seeds`) instead of today's
    /// conditions alone; writes `matrix.json`, `matrix.csv` and `matrix-hm.png` to `--out`.
    #[arg(long)]
    matrix: bool,
    /// Matrix cells to run (default: all; see `CELLS`).
    #[arg(long, value_delimiter = ',')]
    cells: Vec<String>,
    /// Matrix seeds (reported; the parameters were tuned on seed 1, of seeds 1–3).
    #[arg(long, value_delimiter = ',', default_values_t = [11u64, 12, 13])]
    seeds: Vec<u64>,
    /// The patrols' header poses are their true poses (default: with the world's odometry
    /// drift and noise, as a patrol's are; the matrix's cells say their own).
    #[arg(long)]
    true_poses: bool,
    /// Lighting-only runs per environment and seed (nothing moved; the lighting of change1,
    /// change2, …): every change they report is false.
    #[arg(long, default_value_t = 1)]
    lighting_runs: u32,
}

/// The evaluation matrix's cells: today's conditions, each factor alone, and the field with
/// all of them at once. `pose_noise` (odometry error on the patrol's poses) is a tenth cell
/// beside the nine of issue 17.
pub const CELLS: [(&str, Conditions); 10] = [
    ("today", Conditions::TODAY),
    ("route_offset", Conditions { route: Some(Route::Offset { mm: 400 }), ..Conditions::TODAY }),
    ("route_reversed", Conditions { route: Some(Route::Reversed), ..Conditions::TODAY }),
    ("route_handheld", Conditions { route: Some(Route::Handheld), ..Conditions::TODAY }),
    ("mask_edge_3px", Conditions { mask_edge_px: 3, ..Conditions::TODAY }),
    ("stereo_depth", Conditions { depth: DepthSensor::Stereo, ..Conditions::TODAY }),
    ("pose_noise", Conditions { pose_noise: true, ..Conditions::TODAY }),
    ("relocalised", Conditions { relocalised: true, ..Conditions::TODAY }),
    ("lighting", Conditions { light: LightModel::Field, ..Conditions::TODAY }),
    (
        "field",
        Conditions {
            route: Some(Route::Offset { mm: 400 }),
            depth: DepthSensor::Stereo,
            mask_edge_px: 3,
            pose_noise: true,
            light: LightModel::Field,
            relocalised: true,
        },
    ),
];

/// ROC points `(false positive rate, true positive rate)` of scores against labels, from the
/// highest threshold down, and the AUC (trapezoids; ties handled as one step).
pub fn roc(scored: &[(f32, bool)]) -> (Vec<(f64, f64)>, f64) {
    let pos = scored.iter().filter(|s| s.1).count() as f64;
    let neg = scored.len() as f64 - pos;
    let mut v: Vec<(f32, bool)> = scored.to_vec();
    v.sort_by(|a, b| b.0.total_cmp(&a.0));
    let mut pts = vec![(0.0, 0.0)];
    let (mut tp, mut fp) = (0.0, 0.0);
    let mut i = 0;
    while i < v.len() {
        let s = v[i].0;
        while i < v.len() && v[i].0 == s {
            if v[i].1 {
                tp += 1.0;
            } else {
                fp += 1.0;
            }
            i += 1;
        }
        pts.push((if neg > 0.0 { fp / neg } else { 0.0 }, if pos > 0.0 { tp / pos } else { 0.0 }));
    }
    let auc = pts.windows(2).map(|w| (w[1].0 - w[0].0) * (w[1].1 + w[0].1) / 2.0).sum();
    (pts, auc)
}

/// Best harmonic mean of specificity and sensitivity over the ROC points, and the best
/// specificity at sensitivity ≥ 0.9 and at 1.0.
pub fn operating_points(pts: &[(f64, f64)]) -> (f64, f64, f64) {
    let mut hm: f64 = 0.0;
    let (mut s09, mut s10): (f64, f64) = (0.0, 0.0);
    for &(fpr, tpr) in pts {
        let spec = 1.0 - fpr;
        if spec + tpr > 0.0 {
            hm = hm.max(2.0 * spec * tpr / (spec + tpr));
        }
        if tpr >= 0.9 - 1e-12 {
            s09 = s09.max(spec);
        }
        if tpr >= 1.0 - 1e-12 {
            s10 = s10.max(spec);
        }
    }
    (hm, s09, s10)
}

fn score(c: &Case) -> f32 {
    let l = c.assessment.local_likelihood;
    if l.is_finite() { l } else { 0.5 }
}

fn r4(x: f64) -> f64 {
    (x * 1e4).round() / 1e4
}

/// The agent's decisions at its operating point ([`agent::verdicts::decide`], no VLM): a
/// cluster is *flagged* when it ends `changed`. Sensitivity: true changes flagged; specificity:
/// other clusters not flagged (an `unverified` cluster is not flagged; counted apart).
fn decisions(r: &EnvResult, cfg: &ChangeConfig) -> Value {
    let (mut tp, mut fp, mut tn, mut fn_, mut unv_pos, mut unv_neg) = (0u64, 0u64, 0u64, 0u64, 0u64, 0u64);
    for c in &r.cases {
        let d = agent::verdicts::decide(&c.assessment, cfg, false);
        match (d.state, c.changed) {
            (ipc_types::ChangeState::Changed, true) => tp += 1,
            (ipc_types::ChangeState::Changed, false) => fp += 1,
            (ipc_types::ChangeState::Unverified, true) => unv_pos += 1,
            (ipc_types::ChangeState::Unverified, false) => unv_neg += 1,
            (_, true) => fn_ += 1,
            (_, false) => tn += 1,
        }
    }
    let pos = tp + fn_ + unv_pos;
    let neg = tn + fp + unv_neg;
    let sens = if pos > 0 { tp as f64 / pos as f64 } else { f64::NAN };
    let spec = if neg > 0 { (tn + unv_neg) as f64 / neg as f64 } else { f64::NAN };
    let hm = if sens + spec > 0.0 { 2.0 * sens * spec / (sens + spec) } else { 0.0 };
    let num = |x: f64| if x.is_finite() { json!(r4(x)) } else { Value::Null };
    json!({
        "sensitivity": num(sens), "specificity": num(spec), "hm": num(hm),
        "flagged": tp + fp, "true_flags": tp, "false_flags": fp, "missed": fn_,
        "unverified_changed": unv_pos, "unverified_unchanged": unv_neg,
        "precision": num(if tp + fp > 0 { tp as f64 / (tp + fp) as f64 } else { f64::NAN }),
    })
}

/// False changes of the lighting-only runs: clusters the agent flags where nothing moved.
fn lighting_only(r: &EnvResult, cfg: &ChangeConfig) -> Value {
    let flagged = r
        .lighting_cases
        .iter()
        .filter(|c| {
            agent::verdicts::decide(&c.assessment, cfg, false).state == ipc_types::ChangeState::Changed
        })
        .count();
    json!({
        "runs": r.lighting_runs,
        "clusters": r.lighting_cases.len(),
        "false_changes": flagged,
        "false_changes_per_run": if r.lighting_runs > 0 { json!(r4(flagged as f64 / f64::from(r.lighting_runs))) } else { Value::Null },
    })
}

fn env_json(
    env: Environment,
    r: &EnvResult,
    cfg: &ChangeConfig,
    out: &std::path::Path,
    png_prefix: &str,
) -> Result<Value> {
    let scored: Vec<(f32, bool)> = r.cases.iter().map(|c| (score(c), c.changed)).collect();
    let (pts, auc) = roc(&scored);
    let (hm, s09, s10) = operating_points(&pts);
    let changed = r.cases.iter().filter(|c| c.changed).count();
    let calls_without: usize = r.cases.iter().map(|c| c.assessment.pairs.len()).sum();
    let calls_with: usize =
        r.cases.iter().filter(|c| !c.assessment.prefilter_confident).map(|c| c.assessment.pairs.len()).sum();
    let lost = r
        .cases
        .iter()
        .filter(|c| c.changed && c.assessment.decision == agent::change::prefilter::Prefilter::Present)
        .count();
    let wrong_new = r
        .cases
        .iter()
        .filter(|c| !c.changed && c.assessment.decision == agent::change::prefilter::Prefilter::New)
        .count();
    let unverified = r.cases.iter().filter(|c| !c.assessment.local_likelihood.is_finite()).count();
    let mut ious: Vec<f64> = r.cases.iter().filter_map(|c| c.box_iou).collect();
    ious.sort_by(f64::total_cmp);
    let median_iou = ious.get(ious.len() / 2).copied();
    let mut table = Map::new();
    for q in paper_queries(env) {
        let of_q: Vec<&Case> = r.cases.iter().filter(|c| c.query == q).collect();
        table.insert(
            q.to_owned(),
            json!({"unchanged": of_q.iter().filter(|c| !c.changed).count(), "changed": of_q.iter().filter(|c| c.changed).count()}),
        );
    }
    let png = out.join(format!("roc-{png_prefix}{}.png", env.name()));
    write_roc_png(&png, &pts).with_context(|| format!("writing {}", png.display()))?;
    let runs: Vec<Value> = r
        .runs
        .iter()
        .map(|(name, c)| {
            json!({"run": name, "frames": c.frames, "keyframes": c.keyframes, "simulate_s": r4(c.simulate_s),
                   "fusion_s": r4(c.fusion_s), "change_filter_s": r4(c.assess_s),
                   "relocalised": c.relocalised.map(|(ok, of)| json!({"ok": ok, "offered": of})),
                   "alignment": c.alignment.map(|(state, worst)| json!({"state": state, "worst_centre_error_m": worst.map(r4)}))})
        })
        .collect();
    Ok(json!({
        "clusters": r.cases.len(),
        "changed_clusters": changed,
        "unchanged_clusters": r.cases.len() - changed,
        "table1": table,
        "decisions": decisions(r, cfg),
        "lighting_only": lighting_only(r, cfg),
        "median_changed_box_iou": median_iou.map(r4),
        "auc": r4(auc),
        "hm_best": r4(hm),
        "spec_at_sens_0_9": r4(s09),
        "spec_at_sens_1_0": r4(s10),
        "vlm_calls_without_prefilter": calls_without,
        "vlm_calls_with_prefilter": calls_with,
        "vlm_calls_saved_pct": if calls_without > 0 { r4(100.0 * (1.0 - calls_with as f64 / calls_without as f64)) } else { 0.0 },
        "sensitivity_loss_from_prefilter": if changed > 0 { r4(lost as f64 / changed as f64) } else { 0.0 },
        "prefilter_confident_new_but_unchanged": wrong_new,
        "unverified_clusters": unverified,
        "wall_s": r4(r.wall_s),
        "runs": runs,
        "roc_png": png.display().to_string(),
    }))
}

/// Draws the ROC curve (and the diagonal) on a 256×256 white PNG.
fn write_roc_png(path: &std::path::Path, pts: &[(f64, f64)]) -> Result<()> {
    const S: usize = 256;
    const M: usize = 16;
    let mut img = vec![255u8; S * S * 3];
    let mut put = |x: f64, y: f64, c: [u8; 3]| {
        let u = (M as f64 + x * (S - 2 * M) as f64).round() as usize;
        let v = (S - M) as f64 - y * (S - 2 * M) as f64;
        let v = v.round() as usize;
        if u < S && v < S {
            img[(v * S + u) * 3..(v * S + u) * 3 + 3].copy_from_slice(&c);
        }
    };
    for i in 0..=400 {
        let t = f64::from(i) / 400.0;
        put(t, t, [180, 180, 180]);
        put(t, 0.0, [0, 0, 0]);
        put(0.0, t, [0, 0, 0]);
    }
    for w in pts.windows(2) {
        for i in 0..=100 {
            let t = f64::from(i) / 100.0;
            put(w[0].0 + (w[1].0 - w[0].0) * t, w[0].1 + (w[1].1 - w[0].1) * t, [200, 30, 30]);
        }
    }
    let f = std::fs::File::create(path)?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(f), S as u32, S as u32);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    enc.write_header()?.write_image_data(&img)?;
    Ok(())
}

/// Runs the benchmark.
pub fn run(args: &ChangeArgs) -> Result<()> {
    if args.matrix {
        return run_matrix(args);
    }
    let started = Instant::now();
    let envs = if args.env.is_empty() { Environment::ALL.to_vec() } else { args.env.clone() };
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let work = args.out.join("archive");
    let _ = std::fs::remove_dir_all(&work);
    let cfg = ChangeConfig::default();
    let cond = Conditions { pose_noise: !args.true_poses, ..Conditions::TODAY };
    let mut per_env = Map::new();
    let mut all_cases = Vec::new();
    let mut meets = true;
    for env in envs {
        eprintln!("change: {env} (seed {}, {} change runs)…", args.seed, args.change_runs);
        let r = evaluate_env(
            env,
            args.seed,
            args.change_runs,
            args.lighting_runs,
            &Conditions::TODAY,
            &cfg,
            &work,
        )?;
        let j = env_json(env, &r, &cfg, &args.out, "")?;
        let hm = j["hm_best"].as_f64().unwrap_or(0.0);
        let saved = j["vlm_calls_saved_pct"].as_f64().unwrap_or(0.0);
        let loss = j["sensitivity_loss_from_prefilter"].as_f64().unwrap_or(1.0);
        meets &= hm >= 0.9 && saved >= 50.0 && loss == 0.0;
        if !args.json {
            print_env(env, &j);
        }
        for c in &r.cases {
            all_cases.push(json!({
                "env": env.name(), "run": c.run, "query": c.query, "cluster_id": c.summary.cluster_id,
                "voxels": c.summary.voxels, "changed": c.changed, "box_iou": c.box_iou, "objects": c.objects,
                "local_likelihood": c.assessment.local_likelihood, "photometric": c.assessment.photometric,
                "prefilter_score": c.assessment.prefilter.score, "prefilter": c.assessment.decision,
                "geometric_verdict": c.assessment.prefilter.verdict,
                "present": c.assessment.prefilter.present, "through": c.assessment.prefilter.through,
                "occluded": c.assessment.prefilter.occluded, "no_depth": c.assessment.prefilter.no_depth,
                "prefilter_keyframes": c.assessment.prefilter.keyframes,
                "pairs": c.assessment.pairs.len(),
            }));
        }
        per_env.insert(env.name().to_owned(), j);
    }
    let clusters_path = args.out.join("clusters.json");
    std::fs::write(&clusters_path, serde_json::to_vec_pretty(&all_cases)?)?;
    if !args.keep_archive {
        let _ = std::fs::remove_dir_all(&work);
    }
    let report = json!({
        "bench": "change",
        "host": Host::detect(),
        "config": {
            "seed": args.seed,
            "tuned_on_seed": 1,
            "change_runs": args.change_runs,
            "lighting_only_runs": args.lighting_runs,
            "conditions": format!("{cond:?}"),
            "scorer": "local (geometric prefilter + photometric), no VLM",
            "change": serde_json::to_value(&cfg)?,
            "labels": "changed = the cluster's centroid lies on an object added since the baseline (its box grown by 5 cm; agent::report::truth)",
        },
        "environments": per_env,
        "clusters_json": clusters_path.display().to_string(),
        "expected": {"hm_best_min": 0.9, "vlm_calls_saved_pct_min": 50.0, "sensitivity_loss_from_prefilter": 0.0},
        "meets_expectations": meets,
        "wall_s": r4(started.elapsed().as_secs_f64()),
    });
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        println!("meets expectations: {meets} ({:.0} s)", started.elapsed().as_secs_f64());
    }
    Ok(())
}

fn print_env(env: Environment, j: &Value) {
    println!("\n{env}: {} clusters ({} changed)", j["clusters"], j["changed_clusters"]);
    println!("  {:<16} {:>9} {:>7}", "query", "unchanged", "changed");
    if let Some(t) = j["table1"].as_object() {
        for (q, v) in t {
            println!("  {:<16} {:>9} {:>7}", q, v["unchanged"], v["changed"]);
        }
    }
    let d = &j["decisions"];
    println!(
        "  the agent's decisions (operating point): sensitivity {}  specificity {}  HM {}  flagged {} ({} false)  unverified {}+{}",
        d["sensitivity"],
        d["specificity"],
        d["hm"],
        d["flagged"],
        d["false_flags"],
        d["unverified_changed"],
        d["unverified_unchanged"]
    );
    println!(
        "  likelihood: AUC {}  HM best {}  spec@sens0.9 {}  spec@sens1.0 {}  median changed-box IoU {}",
        j["auc"], j["hm_best"], j["spec_at_sens_0_9"], j["spec_at_sens_1_0"], j["median_changed_box_iou"]
    );
    println!(
        "  VLM calls {} → {} with the prefilter ({}% saved), sensitivity lost {}, wall {} s",
        j["vlm_calls_without_prefilter"],
        j["vlm_calls_with_prefilter"],
        j["vlm_calls_saved_pct"],
        j["sensitivity_loss_from_prefilter"],
        j["wall_s"]
    );
}

#[cfg(test)]
mod tests;
