//! Renders a [`RunLog`] as one self-contained HTML page: inline CSS, evidence images as
//! base64 `data:` URIs, the ROC as inline SVG, no script or style from the network.
//!
//! Order: header (site, run, baseline, agent version, config fingerprint, log integrity),
//! notes (truncation, missing channels, every bound that left something out), counts per
//! query, the ROC when ground truth is known, changed clusters with their evidence, the
//! unverified/undecided ones, then the unchanged ones (most likely first, bounded).
//!
//! A small inline script marks each `<img>` with `data-loaded="1|0"` (from `naturalWidth`) and
//! writes the totals into `#image-check`, so a headless browser's DOM dump shows whether every
//! image decoded.

use std::fmt::Write as _;

use base64::Engine as _;
use serde::Serialize;

use super::roc::{Roc, roc};
use super::{Cluster, ReportOptions, RunLog, State};
use crate::record::topics;

/// The page and what it holds.
#[derive(Debug, Clone, Serialize)]
pub struct Rendered {
    /// The page.
    #[serde(skip)]
    pub html: String,
    /// Evidence images embedded.
    pub images_embedded: usize,
    /// Evidence images held but not embedded (count or byte cap, or their cluster not listed).
    pub images_omitted: usize,
    /// Clusters per state.
    pub counts: Vec<(String, [usize; 4])>,
    /// Changed / unverified / unchanged clusters listed and left out.
    pub listed: [(usize, usize); 3],
    /// The ROC, when ground truth is known.
    pub roc: Option<Roc>,
    /// Clusters with a label, and labels naming no cluster of the log.
    pub truth: Option<(usize, usize)>,
}

fn esc(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&#39;"),
            c => o.push(c),
        }
    }
    o
}

fn num(v: Option<f32>) -> String {
    v.map_or_else(|| "–".into(), |x| format!("{x:.2}"))
}

const CSS: &str = r#"
body{font:14px/1.4 system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;margin:0;background:#f4f5f7;color:#1d2129}
main{max-width:1280px;margin:0 auto;padding:16px 24px 48px}
h1{font-size:22px;margin:8px 0 4px}h2{font-size:18px;margin:28px 0 8px;border-bottom:1px solid #d0d4da;padding-bottom:4px}
table{border-collapse:collapse;background:#fff}td,th{border:1px solid #d0d4da;padding:3px 8px;text-align:left;vertical-align:top}
th{background:#eceef2}td.n{text-align:right;font-variant-numeric:tabular-nums}
.meta td:first-child{font-weight:600;background:#f8f9fb}
.notes{background:#fff8e1;border:1px solid #f0c36d;padding:8px 12px;margin:12px 0}.notes li{margin:2px 0}
.card{background:#fff;border:1px solid #d0d4da;border-left:6px solid #999;margin:12px 0;padding:10px 12px}
.card.changed{border-left-color:#d32f2f}.card.unchanged{border-left-color:#2e7d32}.card.unverified,.card.candidate{border-left-color:#9e9e9e}
.card h3{margin:0 0 6px;font-size:16px}.badge{display:inline-block;padding:0 6px;border-radius:3px;color:#fff;font-size:12px;margin-left:6px;vertical-align:middle}
.b-changed{background:#d32f2f}.b-unchanged{background:#2e7d32}.b-unverified,.b-candidate{background:#757575}.b-true{background:#6a1b9a}.b-false{background:#455a64}
.facts{display:flex;flex-wrap:wrap;gap:4px 18px;margin-bottom:8px;color:#333}.facts b{color:#000}
.imgs{display:flex;flex-wrap:wrap;gap:8px}.imgs img{max-width:600px;width:100%;height:auto;border:1px solid #bbb;background:#eee}
.muted{color:#666}svg{background:#fff;border:1px solid #d0d4da}
details pre{white-space:pre-wrap;background:#fff;border:1px solid #d0d4da;padding:8px;max-height:400px;overflow:auto}
"#;

const SCRIPT: &str = r#"
window.addEventListener('load',function(){var imgs=document.getElementsByTagName('img'),ok=0;
for(var i=0;i<imgs.length;i++){var l=imgs[i].complete&&imgs[i].naturalWidth>0;imgs[i].setAttribute('data-loaded',l?'1':'0');if(l)ok++;}
var c=document.getElementById('image-check');c.setAttribute('data-total',imgs.length);c.setAttribute('data-loaded',ok);
c.setAttribute('data-done','1');c.textContent=ok+' of '+imgs.length+' images decoded in this browser';});
"#;

/// Embeds images under the count and byte caps.
struct Budget {
    images_left: usize,
    bytes_left: u64,
    embedded: usize,
    omitted: usize,
}

impl Budget {
    fn images(&mut self, out: &mut String, c: &Cluster, per_cluster: usize) {
        let mut shown = 0;
        out.push_str("<div class=\"imgs\">");
        for (i, jpeg) in c.images.iter().enumerate() {
            if i >= per_cluster || self.images_left == 0 || jpeg.len() as u64 > self.bytes_left {
                self.omitted += 1;
                continue;
            }
            self.images_left -= 1;
            self.bytes_left -= jpeg.len() as u64;
            self.embedded += 1;
            shown += 1;
            let b64 = base64::engine::general_purpose::STANDARD.encode(jpeg);
            let _ = write!(
                out,
                "<img alt=\"evidence {} #{} view {}: baseline left, current right\" src=\"data:image/jpeg;base64,{b64}\">",
                esc(&c.query),
                c.cluster_id,
                i + 1
            );
        }
        out.push_str("</div>");
        let missing = c.images_seen as usize - shown.min(c.images_seen as usize);
        if c.images_seen == 0 {
            out.push_str("<p class=\"muted\">No evidence image in the log for this cluster.</p>");
        } else if missing > 0 {
            let _ = write!(
                out,
                "<p class=\"muted\">{missing} of {} evidence images not shown (report bounds).</p>",
                c.images_seen
            );
        }
    }
}

fn card(out: &mut String, c: &Cluster, budget: &mut Budget, per_cluster: usize) {
    let s = c.state.name();
    let _ = write!(
        out,
        "<div class=\"card {s}\" id=\"c-{}-{}\"><h3>{} #{}<span class=\"badge b-{s}\">{s}</span>",
        esc(&c.query.replace(' ', "_")),
        c.cluster_id,
        esc(&c.query),
        c.cluster_id
    );
    match c.truth {
        Some(true) => out.push_str("<span class=\"badge b-true\">truth: changed</span>"),
        Some(false) => out.push_str("<span class=\"badge b-false\">truth: unchanged</span>"),
        None => {}
    }
    out.push_str("</h3><div class=\"facts\">");
    let votes = c
        .vlm_votes
        .filter(|v| v[1] > 0)
        .map_or_else(|| "–".into(), |v| format!("{} of {} say new", v[0], v[1]));
    let prefilter = if c.prefilter.is_empty() {
        num(c.prefilter_score)
    } else {
        format!("{} ({})", esc(&c.prefilter), num(c.prefilter_score))
    };
    let by = if c.decided_by.is_empty() { "–".to_owned() } else { esc(&c.decided_by) };
    let _ = write!(
        out,
        "<span>likelihood <b>{}</b></span><span>prefilter <b>{prefilter}</b></span><span>local <b>{}</b></span>\
         <span>VLM votes <b>{votes}</b></span><span>decided by <b>{by}</b></span>",
        num(c.likelihood),
        num(c.local_likelihood)
    );
    if let Some(v) = c.voxels {
        let _ = write!(out, "<span>voxels <b>{v}</b></span>");
    }
    if let Some(p) = c.centroid_m {
        let _ = write!(out, "<span>centroid <b>{:.2}, {:.2}, {:.2} m</b></span>", p[0], p[1], p[2]);
    }
    if !c.reason.is_empty() {
        let _ = write!(out, "<span>why <b>{}</b></span>", esc(&c.reason));
    }
    out.push_str("</div>");
    budget.images(out, c, per_cluster);
    out.push_str("</div>");
}

fn roc_svg(out: &mut String, r: &Roc, actual: Option<(f64, f64)>) {
    // Room on the left for the tick labels and the rotated axis title.
    let (w, m, ml) = (380.0, 40.0, 60.0);
    let s = w - m - ml;
    let x = |f: f64| ml + f * s;
    let y = |t: f64| w - m - t * s;
    let _ = write!(
        out,
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{w}\" viewBox=\"0 0 {w} {w}\" role=\"img\" aria-label=\"ROC curve\">"
    );
    for i in 0..=4 {
        let f = i as f64 / 4.0;
        let _ = write!(
            out,
            "<line x1=\"{}\" y1=\"{}\" x2=\"{}\" y2=\"{}\" stroke=\"#e3e5e8\"/><line x1=\"{}\" y1=\"{}\" x2=\"{}\" y2=\"{}\" stroke=\"#e3e5e8\"/>\
             <text x=\"{}\" y=\"{}\" font-size=\"11\" text-anchor=\"middle\">{f:.2}</text><text x=\"{}\" y=\"{}\" font-size=\"11\" text-anchor=\"end\">{f:.2}</text>",
            x(f),
            y(0.0),
            x(f),
            y(1.0),
            x(0.0),
            y(f),
            x(1.0),
            y(f),
            x(f),
            y(0.0) + 16.0,
            x(0.0) - 4.0,
            y(f) + 4.0
        );
    }
    let _ = write!(
        out,
        "<line x1=\"{}\" y1=\"{}\" x2=\"{}\" y2=\"{}\" stroke=\"#aaa\" stroke-dasharray=\"4 4\"/>",
        x(0.0),
        y(0.0),
        x(1.0),
        y(1.0)
    );
    let pts: Vec<String> = r.points.iter().map(|p| format!("{:.1},{:.1}", x(p.fpr), y(p.tpr))).collect();
    let _ = write!(
        out,
        "<polyline fill=\"none\" stroke=\"#1565c0\" stroke-width=\"2.5\" points=\"{}\"/>",
        pts.join(" ")
    );
    let _ = write!(
        out,
        "<circle cx=\"{:.1}\" cy=\"{:.1}\" r=\"5\" fill=\"#1565c0\"><title>best HM {:.2} at likelihood ≥ {:.2}</title></circle>",
        x(r.best.fpr),
        y(r.best.tpr),
        r.best_hm,
        r.best.threshold
    );
    if let Some((fpr, tpr)) = actual {
        let _ = write!(
            out,
            "<rect x=\"{:.1}\" y=\"{:.1}\" width=\"10\" height=\"10\" fill=\"#d32f2f\"><title>the agent's verdicts</title></rect>",
            x(fpr) - 5.0,
            y(tpr) - 5.0
        );
    }
    let _ = write!(
        out,
        "<text x=\"{}\" y=\"{}\" font-size=\"12\" text-anchor=\"middle\">false-positive rate (1 − specificity)</text>\
         <text x=\"14\" y=\"{}\" font-size=\"12\" text-anchor=\"middle\" transform=\"rotate(-90 14 {})\">true-positive rate (sensitivity)</text></svg>",
        x(0.5),
        w - 6.0,
        y(0.5),
        y(0.5)
    );
}

/// Renders the page. `truth`: clusters labelled and labels without a cluster, when ground
/// truth was applied.
pub fn render(log: &RunLog, truth: Option<(usize, usize)>, opts: &ReportOptions) -> Rendered {
    let mut out = String::with_capacity(64 * 1024);
    let h = log.header.clone().unwrap_or_default();
    let run = if h.get("name").is_empty() { "unknown run" } else { h.get("name") };
    let _ = write!(
        out,
        "<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\"><meta name=\"viewport\" content=\"width=device-width,initial-scale=1\">\
         <title>Vigil report: {}</title><style>{CSS}</style><script>{SCRIPT}</script></head><body><main>",
        esc(run)
    );
    let _ = write!(out, "<h1>Vigil run report: {}</h1>", esc(run));
    let file_name = std::path::Path::new(&log.file)
        .file_name()
        .map_or(log.file.clone(), |n| n.to_string_lossy().into_owned());
    let integrity = if log.check.ok() {
        "finished, intact".to_owned()
    } else {
        format!("read up to the damage: {}", log.check.problem.as_deref().unwrap_or("not finished"))
    };
    let span = log
        .check
        .log_time_ns
        .map_or("–".into(), |(a, b)| format!("{:.1} s", (b.saturating_sub(a)) as f64 * 1e-9));
    let baseline = if h.get("baseline").is_empty() { "–" } else { h.get("baseline") };
    out.push_str("<table class=\"meta\">");
    for (k, v) in [
        ("Site", esc(h.get("site"))),
        ("Run", format!("{} (id {}, {})", esc(run), esc(h.get("run_id")), esc(h.get("kind")))),
        ("Baseline", esc(baseline)),
        ("Agent version", esc(h.get("version"))),
        (
            "Config",
            if h.config.is_empty() {
                "–".into()
            } else {
                format!("crc32 {} ({} bytes)", h.config_crc32, h.config.len())
            },
        ),
        ("Service prefix", esc(h.get("service_prefix"))),
        (
            "Log",
            format!(
                "{} — {} bytes, {} messages over {span}; {}",
                esc(&file_name),
                log.check.file_bytes,
                log.check.messages,
                esc(&integrity)
            ),
        ),
        ("Queries", esc(&log.queries.join(", "))),
        (
            "VLM",
            if log.vlm.exchanges == 0 {
                "no exchanges recorded".into()
            } else {
                format!(
                    "{} exchanges, {} answered, mean latency {:.2} s, model {}",
                    log.vlm.exchanges,
                    log.vlm.ok,
                    log.vlm.latency_s_sum / log.vlm.exchanges as f64,
                    esc(&log.vlm.models.join(", "))
                )
            },
        ),
    ] {
        let _ = write!(out, "<tr><td>{k}</td><td>{v}</td></tr>");
    }
    out.push_str("</table>");

    // Sections.
    let mut changed: Vec<&Cluster> = log.clusters.values().filter(|c| c.state == State::Changed).collect();
    let mut unverified: Vec<&Cluster> =
        log.clusters.values().filter(|c| matches!(c.state, State::Unverified | State::Candidate)).collect();
    let mut unchanged: Vec<&Cluster> =
        log.clusters.values().filter(|c| c.state == State::Unchanged).collect();
    let key = |c: &&Cluster| {
        (std::cmp::Reverse(c.likelihood.map_or(i64::MIN, |l| (l * 1e6) as i64)), std::cmp::Reverse(c.voxels))
    };
    changed.sort_by_key(key);
    unverified.sort_by_key(|c| std::cmp::Reverse(c.voxels));
    unchanged.sort_by_key(key);

    let mut notes: Vec<String> = Vec::new();
    if log.header.is_none() {
        notes.push("The log has no vigil.run metadata record: site, run and baseline are unknown.".into());
    }
    if !log.check.ok() {
        notes.push(format!(
            "The log is not a finished file ({}); the report shows what was readable before that point.",
            esc(&integrity)
        ));
    }
    if h.get("kind") == "Baseline" {
        notes.push("This is a baseline run: baselines are the reference, their clusters are not compared with anything.".into());
    }
    for (t, what) in [
        (topics::VERDICTS, "no change verdicts"),
        (
            topics::STATUS,
            "no status snapshots (prefilter, local likelihood, VLM votes and decider are unknown)",
        ),
        (topics::EVIDENCE, "no evidence images"),
    ] {
        if !log.has_topic(t) {
            notes.push(format!("Channel <code>{t}</code> is missing or empty: {what}."));
        }
    }
    for (t, schema) in &log.wrong_schema {
        notes.push(format!(
            "Channel <code>{}</code> has schema {:?}, not the expected one: ignored.",
            esc(t),
            esc(schema)
        ));
    }
    for (t, n) in &log.undecodable {
        notes.push(format!("{n} messages on <code>{}</code> did not decode and were skipped.", esc(t)));
    }
    if log.images_unnamed > 0 {
        notes.push(format!(
            "{} evidence images carry no <code>query/cluster_id</code> name and were skipped.",
            log.images_unnamed
        ));
    }
    if let Some(total) = log.clusters_total
        && total > log.clusters.len() as u64
    {
        notes.push(format!(
            "The agent held {total} hypotheses; its status snapshots list the largest {}, so the others are not in this report unless they got a verdict.",
            log.clusters.len()
        ));
    }
    if log.clusters_not_tracked > 0 {
        notes.push(format!(
            "More than {} clusters: {} messages about further ones were not read (report bound).",
            opts.max_clusters, log.clusters_not_tracked
        ));
    }
    if log.late_verdicts.0 > 0 {
        notes.push(format!(
            "{} verdicts were decided after an agent restart, from VLM work left pending, and are taken from {}.",
            log.late_verdicts.0,
            esc(&log.late_verdicts.1)
        ));
    }
    if log.superseded > 0 {
        notes.push(format!(
            "{} hypotheses of earlier status snapshots were merged into others as the map grew, without a verdict: left out.",
            log.superseded
        ));
    }
    if !log.recorder_drops.is_empty() {
        let list: Vec<String> = log.recorder_drops.iter().map(|(k, v)| format!("{} {v}", esc(k))).collect();
        notes.push(format!(
            "The recorder dropped report material at its bounds (so some clusters lack images or verdicts here): {}.",
            list.join(", ")
        ));
    }
    if log.images_not_held > 0 {
        notes.push(format!(
            "{} evidence images were not kept while reading (at most {} per cluster, {} MiB in all).",
            log.images_not_held,
            opts.max_images_per_cluster,
            opts.max_read_image_bytes >> 20
        ));
    }

    let mut counts = Vec::new();
    let mut count_rows = String::new();
    let mut queries = log.queries.clone();
    for c in log.clusters.values() {
        if !queries.contains(&c.query) {
            queries.push(c.query.clone());
        }
    }
    let mut totals = [0usize; 4];
    for q in &queries {
        let mut n = [0usize; 4];
        for c in log.clusters.values().filter(|c| &c.query == q) {
            n[c.state as usize] += 1;
        }
        (0..4).for_each(|i| totals[i] += n[i]);
        let _ = write!(
            count_rows,
            "<tr><td>{}</td><td class=\"n\">{}</td><td class=\"n\">{}</td><td class=\"n\">{}</td><td class=\"n\">{}</td><td class=\"n\">{}</td></tr>",
            esc(q),
            n[0],
            n[1],
            n[2],
            n[3],
            n.iter().sum::<usize>()
        );
        counts.push((q.clone(), n));
    }

    // ROC over labelled clusters with a likelihood.
    let labelled: Vec<&Cluster> = log.clusters.values().filter(|c| c.truth.is_some()).collect();
    let samples: Vec<(f32, bool)> =
        labelled.iter().filter_map(|c| Some((c.likelihood?, c.truth?))).filter(|s| s.0.is_finite()).collect();
    let curve = if truth.is_some() { roc(&samples) } else { None };

    if !notes.is_empty() {
        out.push_str("<div class=\"notes\"><b>Notes</b><ul>");
        for n in &notes {
            let _ = write!(out, "<li>{n}</li>");
        }
        out.push_str("</ul></div>");
    }
    out.push_str("<h2>Counts per query</h2><table><tr><th>query</th><th>changed</th><th>unchanged</th><th>unverified</th><th>undecided</th><th>clusters</th></tr>");
    out.push_str(&count_rows);
    let _ = write!(
        out,
        "<tr><th>all</th><th class=\"n\">{}</th><th class=\"n\">{}</th><th class=\"n\">{}</th><th class=\"n\">{}</th><th class=\"n\">{}</th></tr></table>",
        totals[0],
        totals[1],
        totals[2],
        totals[3],
        totals.iter().sum::<usize>()
    );

    out.push_str("<h2>ROC of the change likelihood</h2>");
    match (truth, &curve) {
        (None, _) => out.push_str(
            "<p class=\"muted\">No ground truth given (<code>vigil report --truth FILE</code>): no ROC.</p>",
        ),
        (Some((n, orphans)), None) => {
            let _ = write!(
                out,
                "<p class=\"muted\">Ground truth labels {n} clusters ({} with a likelihood), {orphans} labels name no cluster of this log: \
                 an ROC needs changed and unchanged clusters with a likelihood.</p>",
                samples.len()
            );
        }
        (Some((n, orphans)), Some(r)) => {
            let decided: Vec<&&Cluster> =
                labelled.iter().filter(|c| matches!(c.state, State::Changed | State::Unchanged)).collect();
            let pos = decided.iter().filter(|c| c.truth == Some(true)).count();
            let neg = decided.len() - pos;
            let tp = decided.iter().filter(|c| c.truth == Some(true) && c.state == State::Changed).count();
            let fp = decided.iter().filter(|c| c.truth == Some(false) && c.state == State::Changed).count();
            let actual = (pos > 0 && neg > 0).then(|| (fp as f64 / neg as f64, tp as f64 / pos as f64));
            out.push_str("<div style=\"display:flex;gap:24px;align-items:flex-start\">");
            roc_svg(&mut out, r, actual);
            let _ = write!(
                out,
                "<table><tr><td>clusters scored</td><td class=\"n\">{} ({} changed, {} unchanged)</td></tr>\
                 <tr><td>AUC</td><td class=\"n\">{:.3}</td></tr>\
                 <tr><td>best HM of sensitivity and specificity</td><td class=\"n\">{:.3} at likelihood ≥ {:.2}</td></tr>",
                r.positives + r.negatives,
                r.positives,
                r.negatives,
                r.auc,
                r.best_hm,
                r.best.threshold
            );
            if let Some((fpr, tpr)) = actual {
                let _ = write!(
                    out,
                    "<tr><td>the agent's verdicts (red square)</td><td class=\"n\">sensitivity {tpr:.2}, specificity {:.2} ({tp} of {pos} changed found, {fp} false alarms)</td></tr>",
                    1.0 - fpr
                );
            }
            let _ = write!(
                out,
                "<tr><td>labelled clusters without a likelihood</td><td class=\"n\">{}</td></tr><tr><td>labels naming no cluster of this log</td><td class=\"n\">{orphans}</td></tr></table></div>",
                n - samples.len()
            );
        }
    }

    let mut budget =
        Budget { images_left: opts.max_images, bytes_left: opts.max_image_bytes, embedded: 0, omitted: 0 };
    let mut listed = [(0usize, 0usize); 3];
    for (i, (title, list, max, images)) in [
        ("Changed", &changed, opts.max_changed, opts.max_images_per_cluster),
        ("Unverified and undecided", &unverified, opts.max_unverified, opts.max_images_per_cluster),
        (
            "Unchanged (most likely to have changed first)",
            &unchanged,
            opts.max_unchanged,
            opts.max_images_per_unchanged,
        ),
    ]
    .into_iter()
    .enumerate()
    {
        let _ = write!(out, "<h2>{title}: {}</h2>", list.len());
        if list.is_empty() {
            out.push_str("<p class=\"muted\">None.</p>");
        }
        for c in list.iter().take(max) {
            card(&mut out, c, &mut budget, images);
        }
        let left = list.len().saturating_sub(max);
        for c in list.iter().skip(max) {
            budget.omitted += c.images.len();
        }
        if left > 0 {
            let _ = write!(
                out,
                "<p class=\"notes\">{left} more {} clusters are not listed (report bound {max}).</p>",
                title.split(' ').next().unwrap_or("").to_lowercase()
            );
        }
        listed[i] = (list.len().min(max), left);
    }
    let _ = write!(
        out,
        "<h2>About this report</h2><p>Built by vigil {} from {}. Evidence images: the baseline view on the left, the patrol's on the right, \
         the cluster boxed in blue. {} images embedded; at most {} images, {} per changed or unverified cluster, {} per unchanged one \
         and {} MiB are embedded{}.</p>\
         <p id=\"image-check\" data-total=\"?\" data-loaded=\"?\" data-done=\"0\">images not checked (scripts off)</p>",
        crate::VERSION,
        esc(&file_name),
        budget.embedded,
        opts.max_images,
        opts.max_images_per_cluster,
        opts.max_images_per_unchanged,
        opts.max_image_bytes >> 20,
        if budget.omitted > 0 {
            format!(", so {} images were left out", budget.omitted)
        } else {
            String::new()
        }
    );
    if !h.config.is_empty() {
        let text: String = h.config.chars().take(opts.max_config_chars).collect();
        let cut = if text.len() < h.config.len() { " (cut)" } else { "" };
        let _ = write!(
            out,
            "<details><summary>Configuration in force{cut}</summary><pre>{}</pre></details>",
            esc(&text)
        );
    }
    out.push_str("</main></body></html>\n");
    Rendered {
        html: out,
        images_embedded: budget.embedded,
        images_omitted: budget.omitted,
        counts,
        listed,
        roc: curve,
        truth,
    }
}
