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

mod pipeline;

use std::path::PathBuf;
use std::time::Instant;

use agent::change::ChangeConfig;
use anyhow::{Context, Result};
use clap::Args;
use sensors::world::Environment;
use serde_json::{Map, Value, json};

use crate::host::Host;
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

/// One row of the matrix: a cell's figures for one environment (or `all`), seeds pooled.
fn matrix_row(cell: &str, env: &str, j: &Value) -> Vec<String> {
    let d = &j["decisions"];
    let v = |x: &Value| if x.is_null() { String::new() } else { x.to_string() };
    vec![
        cell.to_owned(),
        env.to_owned(),
        v(&j["clusters"]),
        v(&j["changed_clusters"]),
        v(&d["sensitivity"]),
        v(&d["specificity"]),
        v(&d["hm"]),
        v(&d["false_flags"]),
        v(&j["auc"]),
        v(&j["hm_best"]),
        v(&j["vlm_calls_saved_pct"]),
        v(&j["sensitivity_loss_from_prefilter"]),
        v(&j["median_changed_box_iou"]),
        v(&j["lighting_only"]["false_changes_per_run"]),
    ]
}

const MATRIX_COLUMNS: [&str; 14] = [
    "cell",
    "env",
    "clusters",
    "changed_clusters",
    "sensitivity",
    "specificity",
    "hm",
    "false_flags",
    "auc",
    "hm_best",
    "vlm_calls_saved_pct",
    "sensitivity_loss_from_prefilter",
    "median_changed_box_iou",
    "false_changes_per_lighting_only_run",
];

/// The evaluation matrix (issue 17): every cell × environment × seed; seeds pooled per cell
/// and environment, and over all environments (`all`).
fn run_matrix(args: &ChangeArgs) -> Result<()> {
    let started = Instant::now();
    let envs = if args.env.is_empty() { Environment::ALL.to_vec() } else { args.env.clone() };
    let cells: Vec<(&str, Conditions)> = if args.cells.is_empty() {
        CELLS.to_vec()
    } else {
        let mut v = Vec::new();
        for name in &args.cells {
            let Some(c) = CELLS.iter().find(|c| c.0 == name) else {
                let known: Vec<&str> = CELLS.iter().map(|c| c.0).collect();
                anyhow::bail!("unknown cell {name:?}; cells: {}", known.join(", "));
            };
            v.push(*c);
        }
        v
    };
    if args.seeds.is_empty() || args.seeds.iter().any(|s| *s <= 3) {
        anyhow::bail!(
            "--seeds: report on seeds other than 1–3 (the parameters were tuned on seed 1 of them)"
        );
    }
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let work = args.out.join("archive");
    let cfg = ChangeConfig::default();
    let mut out_cells = Map::new();
    let mut rows = Vec::new();
    // HM at the operating point per (cell, env column) for the heat map; the last column: all.
    let mut heat: Vec<Vec<Option<f64>>> = Vec::new();
    for (name, cond) in &cells {
        let t = Instant::now();
        let mut all = EnvResult::empty();
        let mut per_env = Map::new();
        let mut heat_row = Vec::new();
        for env in &envs {
            let mut pooled = EnvResult::empty();
            for seed in &args.seeds {
                eprintln!("matrix: {name} / {env} / seed {seed}…");
                let _ = std::fs::remove_dir_all(&work);
                pooled.extend(evaluate_env(
                    *env,
                    *seed,
                    args.change_runs,
                    args.lighting_runs,
                    cond,
                    &cfg,
                    &work,
                )?);
            }
            let j = env_json(*env, &pooled, &cfg, &args.out, &format!("{name}-"))?;
            heat_row.push(j["decisions"]["hm"].as_f64());
            rows.push(matrix_row(name, env.name(), &j));
            all.extend(pooled);
            per_env.insert(env.name().to_owned(), j);
        }
        let mut j_all = decisions(&all, &cfg);
        let mut ious: Vec<f64> = all.cases.iter().filter_map(|c| c.box_iou).collect();
        ious.sort_by(f64::total_cmp);
        j_all["median_changed_box_iou"] = ious.get(ious.len() / 2).map_or(Value::Null, |m| json!(r4(*m)));
        j_all["clusters"] = json!(all.cases.len());
        j_all["changed_clusters"] = json!(all.cases.iter().filter(|c| c.changed).count());
        j_all["lighting_only"] = lighting_only(&all, &cfg);
        heat_row.push(j_all["hm"].as_f64());
        rows.push(matrix_row(name, "all", &json!({"decisions": j_all.clone(), "clusters": j_all["clusters"],
            "changed_clusters": j_all["changed_clusters"], "median_changed_box_iou": j_all["median_changed_box_iou"],
            "lighting_only": j_all["lighting_only"]})));
        heat.push(heat_row);
        out_cells.insert(
            (*name).to_owned(),
            json!({"conditions": format!("{cond:?}"), "environments": per_env, "all": j_all,
                   "wall_s": r4(t.elapsed().as_secs_f64())}),
        );
    }
    if !args.keep_archive {
        let _ = std::fs::remove_dir_all(&work);
    }
    let csv_path = args.out.join("matrix.csv");
    let mut csv = MATRIX_COLUMNS.join(",") + "\n";
    for r in &rows {
        csv += &(r.join(",") + "\n");
    }
    std::fs::write(&csv_path, csv)?;
    let png_path = args.out.join("matrix-hm.png");
    let row_names: Vec<&str> = cells.iter().map(|c| c.0).collect();
    let mut col_names: Vec<&str> = envs.iter().map(|e| e.name()).collect();
    col_names.push("all");
    write_heat_png(&png_path, &row_names, &col_names, &heat)
        .with_context(|| format!("writing {}", png_path.display()))?;
    let report = json!({
        "bench": "change-matrix",
        "host": Host::detect(),
        "config": {
            "seeds": args.seeds,
            "tuned_on_seeds": [1],
            "tuning_note": "parameters were tuned on seed 1 (of seeds 1-3); the matrix reports other seeds only",
            "change_runs": args.change_runs,
            "lighting_only_runs": args.lighting_runs,
            "scorer": "the agent's decisions at its operating point (agent::verdicts::decide, no VLM); likelihood AUC and best-threshold HM beside",
            "change": serde_json::to_value(&cfg)?,
            "labels": "changed = the cluster's centroid lies on an object added since the baseline (its box grown by 5 cm; agent::report::truth)",
            "environments": envs.iter().map(|e| e.name()).collect::<Vec<_>>(),
        },
        "cells": out_cells,
        "csv": csv_path.display().to_string(),
        "heat_map_png": png_path.display().to_string(),
        "wall_s": r4(started.elapsed().as_secs_f64()),
    });
    let json_path = args.out.join("matrix.json");
    std::fs::write(&json_path, serde_json::to_vec_pretty(&report)?)?;
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        println!(
            "{:<16} {:<13} {:>6} {:>6} {:>6} {:>6} {:>6} {:>8}",
            "cell", "env", "sens", "spec", "HM", "AUC", "IoU", "FP/light"
        );
        for r in &rows {
            println!(
                "{:<16} {:<13} {:>6} {:>6} {:>6} {:>6} {:>6} {:>8}",
                r[0], r[1], r[4], r[5], r[6], r[8], r[12], r[13]
            );
        }
        println!("matrix: {} cells in {:.0} s", cells.len(), started.elapsed().as_secs_f64());
    }
    Ok(())
}

/// Width and height of a heat map square, pixels.
const SQUARE: [usize; 2] = [104, 24];
/// Side of a glyph of the bitmap font, pixels.
const GLYPH: usize = 8;

/// Writes `text` in black at `(x, y)` (top left) into an RGB image `w` pixels wide.
fn draw_text(img: &mut [u8], w: usize, x: usize, y: usize, text: &str) {
    for (k, ch) in text.chars().enumerate() {
        let glyph = font8x8::legacy::BASIC_LEGACY.get(ch as usize).copied().unwrap_or([0; 8]);
        for (row, bits) in glyph.iter().enumerate() {
            for col in 0..GLYPH {
                if bits & (1 << col) != 0 {
                    let (px, py) = (x + k * GLYPH + col, y + row);
                    if px < w && (py * w + px) * 3 + 3 <= img.len() {
                        img[(py * w + px) * 3..(py * w + px) * 3 + 3].fill(0);
                    }
                }
            }
        }
    }
}

/// The heat map: one row per cell (named on the left), one column per environment and a last
/// for all (named on top); each square coloured by the HM of the agent's decisions (red 0 →
/// green 1, grey: none) with its value written in it.
fn write_heat_png(
    path: &std::path::Path,
    rows: &[&str],
    cols: &[&str],
    heat: &[Vec<Option<f64>>],
) -> Result<()> {
    let [sw, sh] = SQUARE;
    let left = GLYPH * rows.iter().map(|r| r.len()).max().unwrap_or(0) + GLYPH;
    let top = 2 * GLYPH;
    let n_cols = heat.iter().map(Vec::len).max().unwrap_or(0).max(cols.len()).max(1);
    let (w, h) = (left + n_cols * sw, top + heat.len().max(1) * sh);
    let mut img = vec![255u8; w * h * 3];
    for (c, name) in cols.iter().enumerate() {
        draw_text(&mut img, w, left + c * sw + 4, GLYPH / 2, name);
    }
    for (r, row) in heat.iter().enumerate() {
        let y0 = top + r * sh;
        if let Some(name) = rows.get(r) {
            draw_text(&mut img, w, 2, y0 + (sh - GLYPH) / 2, name);
        }
        for (c, v) in row.iter().enumerate() {
            let x0 = left + c * sw;
            let rgb = match v {
                Some(x) if x.is_finite() => {
                    let x = x.clamp(0.0, 1.0);
                    [((1.0 - x) * 220.0) as u8, (x * 200.0) as u8, 40]
                }
                _ => [160, 160, 160],
            };
            for y in y0 + 1..y0 + sh - 1 {
                for x in x0 + 1..x0 + sw - 1 {
                    img[(y * w + x) * 3..(y * w + x) * 3 + 3].copy_from_slice(&rgb);
                }
            }
            let label = match v {
                Some(x) if x.is_finite() => format!("{x:.2}"),
                _ => "-".to_owned(),
            };
            draw_text(&mut img, w, x0 + (sw - GLYPH * label.len()) / 2, y0 + (sh - GLYPH) / 2, &label);
        }
    }
    let f = std::fs::File::create(path)?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(f), w as u32, h as u32);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    enc.write_header()?.write_image_data(&img)?;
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
mod tests {
    use super::*;

    #[test]
    fn the_matrix_has_today_each_factor_alone_and_the_field_with_all() {
        let names: std::collections::BTreeSet<&str> = CELLS.iter().map(|c| c.0).collect();
        assert_eq!(names.len(), CELLS.len(), "cell names are unique");
        assert_eq!(CELLS[0], ("today", Conditions::TODAY));
        let t = Conditions::TODAY;
        let differs = |c: &Conditions| {
            [
                c.route != t.route,
                c.depth != t.depth,
                c.mask_edge_px != t.mask_edge_px,
                c.pose_noise != t.pose_noise,
                c.light != t.light,
                c.relocalised != t.relocalised,
            ]
        };
        for (name, c) in &CELLS[1..CELLS.len() - 1] {
            assert_eq!(differs(c).iter().filter(|d| **d).count(), 1, "{name} changes one factor");
        }
        let (name, field) = CELLS[CELLS.len() - 1];
        assert_eq!(name, "field");
        assert!(differs(&field).iter().all(|d| *d), "the field cell changes every factor");
    }

    #[test]
    fn the_heat_map_has_a_named_square_per_cell_and_environment() {
        let dir = std::env::temp_dir().join(format!("vigil-heat-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("h.png");
        let heat = [vec![Some(1.0), Some(0.0), None], vec![Some(0.5), None, Some(0.9)]];
        write_heat_png(&p, &["today", "field"], &["home", "office", "all"], &heat).unwrap();
        let mut reader =
            png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&p).unwrap())).read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        let [sw, sh] = SQUARE;
        let left = GLYPH * 6;
        let top = 2 * GLYPH;
        assert_eq!((info.width as usize, info.height as usize), (left + 3 * sw, top + 2 * sh));
        let w = info.width as usize;
        let px =
            |x: usize, y: usize| [buf[(y * w + x) * 3], buf[(y * w + x) * 3 + 1], buf[(y * w + x) * 3 + 2]];
        // Near each square's left edge, away from its text.
        let at = |r: usize, c: usize| px(left + c * sw + 4, top + r * sh + sh / 2);
        assert_eq!(at(0, 0), [0, 200, 40], "HM 1 is green");
        assert_eq!(at(0, 1), [220, 0, 40], "HM 0 is red");
        assert_eq!(at(0, 2), [160, 160, 160], "no figure is grey");
        // Text: black pixels in the row names' margin, the column names' band and a square.
        let black = |x0: usize, y0: usize, x1: usize, y1: usize| {
            (y0..y1)
                .flat_map(|y| (x0..x1).map(move |x| (x, y)))
                .filter(|&(x, y)| px(x, y) == [0, 0, 0])
                .count()
        };
        assert!(black(0, top, left, top + sh) > 20, "the first row is named");
        assert!(black(left, 0, left + sw, top) > 20, "the first column is named");
        assert!(black(left + 1, top + 1, left + sw - 1, top + sh - 1) > 20, "the value is written");
        assert_eq!(black(0, 0, left, top), 0, "the corner is blank");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn roc_of_a_perfect_and_a_useless_score() {
        let perfect = [(0.9, true), (0.8, true), (0.2, false), (0.1, false)];
        let (pts, auc) = roc(&perfect);
        assert!((auc - 1.0).abs() < 1e-12);
        assert_eq!(operating_points(&pts), (1.0, 1.0, 1.0));
        let tied = [(0.5, true), (0.5, false)];
        let (pts, auc) = roc(&tied);
        assert!((auc - 0.5).abs() < 1e-12);
        assert_eq!(operating_points(&pts).2, 0.0);
    }
}
