//! Records and summary → the files of an evaluation folder: `frames.jsonl`, `summary.json`,
//! `summary.md`, `success.svg`, `precision.svg`. Only what is passed in is written, so the same
//! records give the same files wherever they were computed.

use std::fmt::Write as _;
use std::io::{BufWriter, Write as _};
use std::path::Path;

use super::markdown::Table;
use super::metrics::{self, PRECISION_MAX_DISTANCE, SUCCESS_MAX_OVERLAP};
use super::plot::{self, Series};
use super::record::FrameRecord;
use super::summary::{Bucket, ClassSummary, Summary};
use crate::error::{Error, Result};

pub const FRAMES_FILE: &str = "frames.jsonl";
pub const SUMMARY_JSON_FILE: &str = "summary.json";
pub const SUMMARY_MD_FILE: &str = "summary.md";
pub const SUCCESS_PLOT_FILE: &str = "success.svg";
pub const PRECISION_PLOT_FILE: &str = "precision.svg";

/// Writes every output file into `out` (created if needed).
pub fn write_all(out: &Path, records: &[FrameRecord], summary: &Summary) -> Result<()> {
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
    write_frames(&out.join(FRAMES_FILE), records)?;
    write_summary_json(&out.join(SUMMARY_JSON_FILE), summary)?;
    let md = out.join(SUMMARY_MD_FILE);
    std::fs::write(&md, summary_markdown(summary)).map_err(|e| Error::io(&md, e))?;
    write_plots(out, summary)
}

/// One JSON object per line, in the order given.
pub fn write_frames(path: &Path, records: &[FrameRecord]) -> Result<()> {
    let file = std::fs::File::create(path).map_err(|e| Error::io(path, e))?;
    let mut w = BufWriter::new(file);
    for r in records {
        let line = serde_json::to_string(r)
            .map_err(|e| Error::invalid_file(path, format!("cannot encode a frame record: {e}")))?;
        writeln!(w, "{line}").map_err(|e| Error::io(path, e))?;
    }
    w.flush().map_err(|e| Error::io(path, e))
}

/// Reads `frames.jsonl` back (e.g. to re-summarise a finished run).
pub fn read_frames(path: &Path) -> Result<Vec<FrameRecord>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| serde_json::from_str(l).map_err(|e| Error::parse(path, i + 1, e.to_string())))
        .collect()
}

pub fn write_summary_json(path: &Path, summary: &Summary) -> Result<()> {
    let mut text = serde_json::to_string_pretty(summary)
        .map_err(|e| Error::invalid_file(path, format!("cannot encode the summary: {e}")))?;
    text.push('\n');
    std::fs::write(path, text).map_err(|e| Error::io(path, e))
}

fn fmt_score(v: Option<f64>) -> String {
    v.map_or_else(|| "–".to_string(), |v| format!("{v:.2}"))
}

/// The markdown report: the main table, then each class's difficulty breakdown.
pub fn summary_markdown(summary: &Summary) -> String {
    let c = &summary.config;
    let mut md = String::new();
    // `write!` into a String cannot fail; the results are ignored for that reason.
    let _ = writeln!(md, "# Evaluation: {} / {}\n", c.split, c.class);
    let _ = writeln!(
        md,
        "search `{}`, scorer `{}`, {} candidates, aggregation `{}`, oracle {}, seed {}, R_rect {}\n",
        c.search,
        c.scorer,
        c.candidates,
        c.aggregation,
        c.oracle,
        c.seed,
        if c.apply_rect { "applied" } else { "dropped" }
    );
    let _ = writeln!(md, "Command: `{}`\n", summary.command);
    let _ = writeln!(md, "Data fingerprint: `{}`\n", summary.data_fingerprint);
    let mut classes = Table::new([
        "Class",
        "Frames",
        "Tracklets",
        "Success",
        "Precision",
        "Best-proposal Success",
        "Best-proposal Precision",
        "FPS",
    ])
    .right_from(1);
    for (name, s) in &summary.classes.0 {
        let (bs, bp) = s
            .best_proposal
            .as_ref()
            .map_or((None, None), |b| (b.success, b.precision));
        classes.row([
            name.clone(),
            s.frames.to_string(),
            s.tracklets.to_string(),
            fmt_score(s.success),
            fmt_score(s.precision),
            fmt_score(bs),
            fmt_score(bp),
            s.fps.map_or_else(|| "–".to_string(), |v| format!("{v:.1}")),
        ]);
    }
    md.push_str(&classes.render());
    let failed: usize = summary
        .classes
        .0
        .iter()
        .filter(|(n, _)| n != super::summary::POOLED)
        .map(|(_, s)| s.failed_frames)
        .sum();
    if failed > 0 {
        let _ = writeln!(
            md,
            "\n{failed} frame(s) where the tracker failed kept the last good box (see `error` in frames.jsonl)."
        );
    }
    lost_section(&mut md, summary);
    for (name, s) in &summary.classes.0 {
        breakdowns(&mut md, name, s);
    }
    md
}

/// How each calibrated class knew when its target was lost (docs/lost.md), and what
/// re-acquisition gained over the paper's tracker.
fn lost_section(md: &mut String, summary: &Summary) {
    let Some(lost) = &summary.config.lost else {
        return;
    };
    let judged: Vec<_> = summary
        .classes
        .0
        .iter()
        .filter_map(|(n, s)| Some((n, s, s.lost_detection.as_ref()?, s.lost.as_ref()?)))
        .collect();
    if judged.is_empty() {
        return;
    }
    let _ = writeln!(
        md,
        "
## Lost target

Re-acquisition `{}`; on target: 3D IoU ≥ {}. Frames to reacquire: \
         from going LOST to REACQUIRED.
",
        lost.reacquire, lost.on_target_iou
    );
    let mut table = Table::new([
        "Class",
        "AUROC",
        "ECE",
        "LOST frames",
        "LOST and off target",
        "Episodes",
        "Reacquired",
        "Frames to reacquire p50 / p90",
        "Success / Precision without re-acquisition",
    ])
    .right_from(1);
    let f3 = |v: Option<f64>| v.map_or_else(|| "–".to_string(), |v| format!("{v:.3}"));
    let pct = |v: Option<f64>| v.map_or_else(|| "–".to_string(), |v| format!("{:.1} %", 100.0 * v));
    for (name, s, d, l) in judged {
        table.row([
            name.clone(),
            f3(d.auroc),
            f3(d.ece),
            pct(Some(l.lost_share)),
            pct(l.lost_off_target),
            l.episodes.to_string(),
            l.reacquired.to_string(),
            l.frames_to_reacquire
                .as_ref()
                .map_or_else(|| "–".to_string(), |f| format!("{} / {}", f.p50, f.p90)),
            s.without_reacquisition.as_ref().map_or_else(
                || "–".to_string(),
                |w| format!("{} / {}", fmt_score(w.success), fmt_score(w.precision)),
            ),
        ]);
    }
    md.push_str(&table.render());
}

fn breakdowns(md: &mut String, name: &str, s: &ClassSummary) {
    for (title, buckets) in [
        ("range from the sensor", &s.by_distance),
        ("points in the ground-truth box", &s.by_points),
        ("occlusion level", &s.by_occlusion),
    ] {
        let _ = writeln!(md, "\n## {name} by {title}\n");
        let mut table = Table::new(["Bucket", "Frames", "Success", "Precision"]).right_from(1);
        for Bucket {
            bucket,
            frames,
            success,
            precision,
        } in buckets
        {
            table.row([
                bucket.clone(),
                frames.to_string(),
                fmt_score(*success),
                fmt_score(*precision),
            ]);
        }
        md.push_str(&table.render());
    }
}

fn write_plots(out: &Path, summary: &Summary) -> Result<()> {
    let success: Vec<Series> = summary
        .classes
        .0
        .iter()
        .filter_map(|(name, s)| {
            Some(Series {
                name,
                values: s.success_curve.as_deref()?,
                auc: s.success?,
            })
        })
        .collect();
    plot::write_curves(
        &out.join(SUCCESS_PLOT_FILE),
        "Success",
        "3D IoU threshold",
        &metrics::thresholds(SUCCESS_MAX_OVERLAP),
        &success,
    )?;
    let precision: Vec<Series> = summary
        .classes
        .0
        .iter()
        .filter_map(|(name, s)| {
            Some(Series {
                name,
                values: s.precision_curve.as_deref()?,
                auc: s.precision?,
            })
        })
        .collect();
    plot::write_curves(
        &out.join(PRECISION_PLOT_FILE),
        "Precision",
        "centre distance threshold (m)",
        &metrics::thresholds(PRECISION_MAX_DISTANCE),
        &precision,
    )
}
