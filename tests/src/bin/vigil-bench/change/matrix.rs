//! The evaluation matrix (`vigil-bench change --matrix`, issue 17): every cell of [`CELLS`] ×
//! environment × seed through the pipeline, seeds pooled per cell and environment and over all
//! environments, written as a table and as a heat map PNG of the decisions' HM.

use std::time::Instant;

use agent::change::ChangeConfig;
use anyhow::{Context, Result};
use sensors::world::Environment;
use serde_json::{Map, Value, json};

use super::pipeline::{Conditions, EnvResult, evaluate_env};
use super::{CELLS, ChangeArgs, decisions, env_json, lighting_only, r4};
use crate::host::Host;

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
pub(super) fn run_matrix(args: &ChangeArgs) -> Result<()> {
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
pub(super) const SQUARE: [usize; 2] = [104, 24];
/// Side of a glyph of the bitmap font, pixels.
pub(super) const GLYPH: usize = 8;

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
pub(super) fn write_heat_png(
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
