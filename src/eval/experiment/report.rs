//! `REPORT.md` and the score-vs-candidates charts, rendered from whatever results exist so the
//! report is current after every run (a missing cell shows "–").

use std::path::Path;

use super::plan::{
    AGGREGATION_CANDIDATES, AGGREGATIONS, LOST_CLASSES, MAIN_CLASSES, ModelVariant, RunSpec,
    SWEEP_CANDIDATES, ablation_runs, aggregation_run, chamfer_runs, lost_runs, main_table_runs,
    search_name, sweep_runs,
};
use super::run::ExperimentContext;
use super::store::{LatencyBreakdown, RunResult};
use crate::config::cli_name;
use crate::error::{Error, Result};
use crate::eval::markdown::Table;
use crate::eval::plot::{self, Axes, Line, SeriesLabelPosition};
use crate::eval::summary::ClassSummary;
use crate::eval::targets;
use crate::kitti::ObjectClass;
use crate::tracker::{ScorerKind, SearchKind};

const CAR: ObjectClass = ObjectClass::Car;

/// Writes `REPORT.md` and the charts.
pub fn write_report(
    ctx: &ExperimentContext,
    results: &[RunResult],
    latency: &[LatencyBreakdown],
) -> Result<()> {
    write_sweep_charts(&ctx.out, results)?;
    let path = ctx.out.join("REPORT.md");
    std::fs::write(&path, render(ctx, results, latency)).map_err(|e| Error::io(&path, e))
}

/// The whole of `REPORT.md`, section by section in the paper's order.
pub fn render(
    ctx: &ExperimentContext,
    results: &[RunResult],
    latency: &[LatencyBreakdown],
) -> String {
    [
        header(ctx),
        targets_section(ctx, results, latency),
        main_table(ctx, results),
        sweep_table(results),
        aggregation_table(results),
        chamfer_table(results),
        ablation_table(results),
        latency_section(ctx, results, latency),
        lost_table(ctx, results),
    ]
    .concat()
}

/// Not in the paper: RPN top-16 judged by each class's calibration (docs/lost.md), with
/// re-acquisition off, by tiles and by a coarse scan, beside the paper's RPN top-16.
fn lost_table(ctx: &ExperimentContext, results: &[RunResult]) -> String {
    let mut md = String::from(
        "\n## Knowing when the target is lost (not in the paper)\n\n\
         RPN top-16 + 3D Siamese judged by its class's calibration (`bevtrack calibrate` on the \
         val split; docs/lost.md): the confidence's AUROC and ECE against 3D IoU ≥ [lost] \
         on_target_iou, the share of frames flagged LOST, the LOST episodes and the frames \
         they took to be REACQUIRED, and the step's p50 latency on frames that follow a \
         TRACKING and a LOST frame. The first row is the paper's tracker of the main table.\n",
    );
    let f3 = |v: Option<f64>| v.map_or_else(|| "–".to_string(), |v| format!("{v:.3}"));
    let ms = |v: Option<f64>| v.map_or_else(|| "–".to_string(), |v| format!("{v:.1}"));
    for class in LOST_CLASSES.into_iter().filter(|c| has_class(ctx, *c)) {
        let mut table = Table::new([
            "Run",
            "Success / Precision",
            "AUROC",
            "ECE",
            "LOST frames",
            "Episodes / reacquired",
            "Frames to reacquire p50 / p90",
            "p50 ms tracking / after LOST",
        ])
        .right_from(1);
        let paper = RunSpec::new(SearchKind::Rpn, 16);
        table.row([
            "paper (not judged)".to_string(),
            own_pair(find(results, class, &paper)),
        ]);
        for spec in lost_runs() {
            let name = format!(
                "re-acquisition {}",
                spec.reacquire.map(|m| cli_name(&m)).unwrap_or_default()
            );
            let Some(r) = find(results, class, &spec) else {
                table.row([name, "–".to_string()]);
                continue;
            };
            let (d, l) = (r.scores.lost_detection.as_ref(), r.scores.lost.as_ref());
            table.row([
                name,
                own_pair(Some(r)),
                f3(d.and_then(|d| d.auroc)),
                f3(d.and_then(|d| d.ece)),
                l.map_or_else(|| "–".into(), |l| format!("{:.1} %", 100.0 * l.lost_share)),
                l.map_or_else(
                    || "–".into(),
                    |l| format!("{} / {}", l.episodes, l.reacquired),
                ),
                l.and_then(|l| l.frames_to_reacquire.as_ref())
                    .map_or_else(|| "–".into(), |f| format!("{} / {}", f.p50, f.p90)),
                l.map_or_else(
                    || "–".into(),
                    |l| {
                        format!(
                            "{} / {}",
                            ms(l.latency_p50_tracking),
                            ms(l.latency_p50_after_lost)
                        )
                    },
                ),
            ]);
        }
        md.push_str(&format!("\n### {class}\n\n{}", table.render()));
    }
    md
}

fn fmt(v: Option<f64>) -> String {
    v.map_or_else(|| "–".to_string(), |v| format!("{v:.1}"))
}

/// "Success / Precision" of a run's own picks, "–" where the run is missing.
fn own_pair(r: Option<&RunResult>) -> String {
    r.map_or_else(
        || "–".to_string(),
        |r| format!("{} / {}", fmt(r.scores.success), fmt(r.scores.precision)),
    )
}

fn bp(s: &ClassSummary) -> (Option<f64>, Option<f64>) {
    s.best_proposal
        .as_ref()
        .map_or((None, None), |b| (b.success, b.precision))
}

fn find<'a>(results: &'a [RunResult], class: ObjectClass, spec: &RunSpec) -> Option<&'a RunResult> {
    results.iter().find(|r| r.class == class && r.spec == *spec)
}

fn has_class(ctx: &ExperimentContext, class: ObjectClass) -> bool {
    ctx.subset.iter().any(|c| c.class == class)
}

/// Title, provenance (command, fingerprints) and what each class evaluates.
fn header(ctx: &ExperimentContext) -> String {
    let rect = if ctx.base.apply_rect {
        "applied"
    } else {
        "dropped"
    };
    let ablation = ctx
        .ablation
        .as_ref()
        .map(|a| format!(", ablation models `{}`", a.whole()))
        .unwrap_or_default();
    let mut subset = Table::new(["Class", "frames evaluated", "of", "tracklets"]).right_from(1);
    for c in &ctx.subset {
        subset.row([
            c.class.to_string(),
            c.frames.to_string(),
            c.frames_in_split.to_string(),
            c.tracklets.to_string(),
        ]);
    }
    format!(
        "# bevtrack — the paper's experiments on the simulated bench test split\n\n\
         Produced by `{command}`.\n\n\
         Split `{split}`, R_rect {rect}, seed {seed}; data fingerprint `{data}`; tracking settings \
         fingerprint `{settings}`; models fingerprint (sha256 over the graphs' sha256) \
         `{models}`{ablation}.\n\n\
         {subset}\n\
         Success / Precision are the OPE AUCs in percent \
         (docs/protocol.md#success-and-precision). \"3D Siamese\" is the \
         tracker's own pick (the learned PointNet score); \"best proposal\" is, in the same run, \
         the candidate closest to the ground truth on each frame.\n\n",
        command = ctx.command,
        split = ctx.base.split,
        seed = ctx.base.seed,
        data = ctx.data_fingerprint,
        settings = ctx.settings_sha256,
        models = ctx.models.whole(),
        subset = subset.render(),
    )
}

/// The Car targets, checked against the whole step of the tracker given the most intra-op
/// threads (the whole machine, which is what the latency target is about).
fn targets_section(
    ctx: &ExperimentContext,
    results: &[RunResult],
    latency: &[LatencyBreakdown],
) -> String {
    if !has_class(ctx, CAR) {
        return String::new();
    }
    let summary = |spec: RunSpec| find(results, CAR, &spec).map(|r| &r.scores);
    let step_p50_ms = latency
        .iter()
        .max_by_key(|b| b.intra_threads)
        .and_then(|b| b.stages.last())
        .map(|&(_, p50, _, _)| p50);
    let checks = targets::check(&targets::TargetInputs {
        rpn16: summary(RunSpec::new(SearchKind::Rpn, 16)),
        kf147: summary(RunSpec::new(SearchKind::Kalman, 147)),
        step_p50_ms,
    });
    format!("## Targets (Car)\n\n{}\n", targets::markdown(&checks))
}

/// Paper Table 1: one table per class of the job.
fn main_table(ctx: &ExperimentContext, results: &[RunResult]) -> String {
    let mut md = String::from("## Main table (paper Table 1)\n\n");
    for &class in MAIN_CLASSES.iter().filter(|&&c| has_class(ctx, c)) {
        let mut table = Table::new([
            "Search",
            "3D Siamese Success",
            "3D Siamese Precision",
            "Best proposal Success",
            "Best proposal Precision",
            "p50 ms",
            "failed frames",
        ])
        .right_from(1);
        for spec in main_table_runs() {
            let Some(r) = find(results, class, &spec) else {
                table.row([spec.label().as_str(), "–", "–", "–", "–", "–", "–"]);
                continue;
            };
            let (bs, bpr) = bp(&r.scores);
            table.row([
                spec.label(),
                fmt(r.scores.success),
                fmt(r.scores.precision),
                fmt(bs),
                fmt(bpr),
                format!("{:.1}", r.latency_ms.p50),
                r.scores.failed_frames.to_string(),
            ]);
        }
        md.push_str(&format!("### {class}\n\n{}\n", table.render()));
    }
    md
}

/// Paper Fig. 4 as a table (the charts are beside it); only the runs that exist.
fn sweep_table(results: &[RunResult]) -> String {
    let mut table = Table::new([
        "Search",
        "C",
        "3D Siamese Success",
        "3D Siamese Precision",
        "Best proposal Success",
        "Best proposal Precision",
    ])
    .right_from(1);
    for spec in sweep_runs() {
        if let Some(r) = find(results, CAR, &spec) {
            let (bs, bpr) = bp(&r.scores);
            table.row([
                cli_name(&spec.search),
                spec.candidates.to_string(),
                fmt(r.scores.success),
                fmt(r.scores.precision),
                fmt(bs),
                fmt(bpr),
            ]);
        }
    }
    format!(
        "## Car: score vs number of candidates (paper Fig. 4)\n\n\
         ![Success](success_vs_candidates.svg) ![Precision](precision_vs_candidates.svg)\n\n{}",
        table.render()
    )
}

/// Paper Table 2: aggregation policies down, candidate counts across.
fn aggregation_table(results: &[RunResult]) -> String {
    let headers = std::iter::once("Aggregation".to_string())
        .chain(AGGREGATION_CANDIDATES.iter().map(|c| format!("top-{c}")));
    let mut table = Table::new(headers).right_from(1);
    for a in AGGREGATIONS {
        let cells = AGGREGATION_CANDIDATES
            .iter()
            .map(|&c| own_pair(find(results, CAR, &aggregation_run(a, c))));
        table.row(std::iter::once(cli_name(&a)).chain(cells));
    }
    format!(
        "\n## Car: model aggregation (paper Table 2), RPN, Success / Precision\n\n{}",
        table.render()
    )
}

/// The learned scorer against the Chamfer distance on the same searches.
fn chamfer_table(results: &[RunResult]) -> String {
    let mut table = Table::new([
        "Search",
        "3D Siamese",
        "Chamfer",
        "Best proposal (Chamfer run)",
    ])
    .right_from(1);
    for chamfer in chamfer_runs() {
        let learned = RunSpec {
            scorer: ScorerKind::Siamese,
            ..chamfer
        };
        let c = find(results, CAR, &chamfer);
        let best = c.map_or_else(
            || "–".to_string(),
            |r| {
                let (s, p) = bp(&r.scores);
                format!("{} / {}", fmt(s), fmt(p))
            },
        );
        table.row([
            chamfer.label(),
            own_pair(find(results, CAR, &learned)),
            own_pair(c),
            best,
        ]);
    }
    format!(
        "\n## Car: learned 3D Siamese vs Chamfer scorer, same frames\n\n\
         The Chamfer distance to the model shape is SC3D's scorer without a network. \
         Success / Precision:\n\n{}",
        table.render()
    )
}

/// Paper Table 3: the models trained with and without shape completion.
fn ablation_table(results: &[RunResult]) -> String {
    let mut table =
        Table::new(["Models", "3D Siamese Success", "3D Siamese Precision"]).right_from(1);
    for spec in ablation_runs() {
        let name = match spec.models {
            ModelVariant::Default => "λcomp as configured (default)",
            ModelVariant::NoCompletion => "λcomp = 0",
        };
        match find(results, CAR, &spec) {
            Some(r) => table.row([
                name.to_string(),
                fmt(r.scores.success),
                fmt(r.scores.precision),
            ]),
            None => table.row([name, "not run", "not run"]),
        };
    }
    format!(
        "\n## Car: shape-completion ablation (paper Table 3), RPN top-16\n\n{}",
        table.render()
    )
}

/// The whole step as the experiment saw it, then the per-stage timings of one tracker alone.
fn latency_section(
    ctx: &ExperimentContext,
    results: &[RunResult],
    latency: &[LatencyBreakdown],
) -> String {
    let mut md = String::from("\n## Per-frame latency at top-16 (Car)\n\n");
    if let Some(r) = find(results, CAR, &RunSpec::new(SearchKind::Rpn, 16)) {
        let l = r.latency_ms;
        md.push_str(&format!(
            "Whole step during the experiment ({} tracklet(s) at a time on the {} cores): \
             p50 {:.1} ms, p90 {:.1} ms, p99 {:.1} ms, mean {:.1} ms.\n\n",
            ctx.threads, ctx.cores, l.p50, l.p90, l.p99, l.mean
        ));
    }
    if latency.is_empty() {
        md.push_str("Stage breakdown not measured in this job.\n");
    } else if ctx.latency_saved {
        md.push_str(
            "The stage timings were measured by an earlier job on the same models and kept in \
             `runs/latency.json` (this job ran with `--no-latency`).\n\n",
        );
    }
    for b in latency {
        let mut table = Table::new(["Stage", "p50 ms", "p99 ms", "mean ms"]).right_from(1);
        for (name, p50, p99, mean) in &b.stages {
            table.row([
                name.clone(),
                format!("{p50:.2}"),
                format!("{p99:.2}"),
                format!("{mean:.2}"),
            ]);
        }
        md.push_str(&format!(
            "Stages, RPN top-16 + 3D Siamese, one tracker alone in the process, {} intra-op \
             thread(s), {} frames of {} Car tracklets (`bench learned` measures the same):\n\n{}\n",
            b.intra_threads,
            b.frames,
            b.tracklets,
            table.render()
        ));
    }
    md
}

/// One line per search: its own pick solid, its best proposal dashed, in the same colour.
fn sweep_lines(results: &[RunResult], success: bool) -> Vec<Line> {
    let mut lines = Vec::new();
    for (colour, search) in [SearchKind::Rpn, SearchKind::Kalman, SearchKind::Particle]
        .into_iter()
        .enumerate()
    {
        let mut chosen = Vec::new();
        let mut best = Vec::new();
        for c in SWEEP_CANDIDATES {
            let Some(r) = find(results, CAR, &RunSpec::new(search, c)) else {
                continue;
            };
            let (bs, bpr) = bp(&r.scores);
            let (own, upper) = if success {
                (r.scores.success, bs)
            } else {
                (r.scores.precision, bpr)
            };
            if let Some(v) = own {
                chosen.push((c as f64, v));
            }
            if let Some(v) = upper {
                best.push((c as f64, v));
            }
        }
        let name = search_name(search);
        lines.push(Line {
            name: format!("{name} + 3D Siamese"),
            points: chosen,
            dashed: false,
            colour,
        });
        lines.push(Line {
            name: format!("{name} best proposal"),
            points: best,
            dashed: true,
            colour,
        });
    }
    lines
}

fn write_sweep_charts(out: &Path, results: &[RunResult]) -> Result<()> {
    for (file, title, success) in [
        (
            "success_vs_candidates.svg",
            "Car Success vs candidates",
            true,
        ),
        (
            "precision_vs_candidates.svg",
            "Car Precision vs candidates",
            false,
        ),
    ] {
        let axes = Axes {
            title,
            x_label: "candidates per frame",
            y_label: if success {
                "Success (%)"
            } else {
                "Precision (%)"
            },
            x_range: (0.0, 150.0),
            y_range: (0.0, 100.0),
            legend: SeriesLabelPosition::UpperRight,
        };
        plot::write_lines(&out.join(file), &axes, &sweep_lines(results, success))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::super::store::LatencyBreakdown;
    use super::super::testing::{context, record};
    use super::*;
    use crate::eval::experiment::run::ClassSubset;
    use crate::eval::record::FrameRecord;
    use crate::eval::summary::Scores;

    #[test]
    fn the_report_opens_with_the_car_targets() {
        let dir = tempfile::tempdir().expect("temp dir");
        let mut ctx = context(dir.path());
        ctx.subset = vec![ClassSubset {
            class: ObjectClass::Car,
            frames: 5,
            frames_in_split: 5,
            tracklets: 1,
        }];
        let records: Vec<FrameRecord> = (0..5)
            .map(|i| record(16 * usize::from(i > 0), 1.0))
            .collect();
        let run = |spec: RunSpec, success: f64, precision: f64, best: f64| {
            let mut r = ctx.save(ObjectClass::Car, &spec, &records).expect("saves");
            r.scores.success = Some(success);
            r.scores.precision = Some(precision);
            r.scores.best_proposal = Some(Scores {
                success: Some(best),
                precision: Some(best),
            });
            r
        };
        let results = [
            run(RunSpec::new(SearchKind::Rpn, 16), 31.9, 41.3, 37.5),
            run(RunSpec::new(SearchKind::Kalman, 147), 20.1, 27.6, 30.0),
        ];
        let latency = [LatencyBreakdown {
            stages: vec![("whole step".into(), 31.0, 40.0, 32.0)],
            frames: 10,
            tracklets: 1,
            intra_threads: 2,
        }];
        write_report(&ctx, &results, &latency).expect("writes");
        let md = std::fs::read_to_string(dir.path().join("REPORT.md")).expect("report");
        let targets = &md[md.find("## Targets (Car)").expect("targets section")..];
        assert!(
            targets.contains("| 37.5 vs 30.0: 1.25× | yes |"),
            "{targets}"
        );
        assert!(targets.contains("| 31.0 ms | **no** |"), "{targets}");
        assert!(!md.contains("measured by an earlier job"), "{md}");
        ctx.latency_saved = true;
        write_report(&ctx, &results, &latency).expect("writes");
        let md = std::fs::read_to_string(dir.path().join("REPORT.md")).expect("report");
        assert!(
            md.contains("measured by an earlier job on the same models"),
            "{md}"
        );
        assert!(md.find("## Targets").expect("targets") < md.find("## Main table").expect("main"));
    }

    #[test]
    fn the_report_states_each_class_subset_before_its_runs_finish() {
        let dir = tempfile::tempdir().expect("temp dir");
        let mut ctx = context(dir.path());
        ctx.subset = vec![ClassSubset {
            class: ObjectClass::Pedestrian,
            frames: 300,
            frames_in_split: 4023,
            tracklets: 12,
        }];
        write_report(&ctx, &[], &[]).expect("writes");
        let md = std::fs::read_to_string(dir.path().join("REPORT.md")).expect("report");
        assert!(md.contains("| Pedestrian | 300 | 4023 | 12 |"), "{md}");
    }

    #[test]
    fn the_core_count_is_the_contexts_and_missing_cells_keep_their_dashes() {
        let dir = tempfile::tempdir().expect("temp dir");
        let mut ctx = context(dir.path());
        ctx.cores = 16;
        ctx.threads = 4;
        ctx.subset = vec![ClassSubset {
            class: ObjectClass::Car,
            frames: 5,
            frames_in_split: 5,
            tracklets: 1,
        }];
        let records: Vec<FrameRecord> = (0..5)
            .map(|i| record(16 * usize::from(i > 0), 1.0))
            .collect();
        let rpn16 = ctx
            .save(
                ObjectClass::Car,
                &RunSpec::new(SearchKind::Rpn, 16),
                &records,
            )
            .expect("saves");
        let md = render(&ctx, &[rpn16], &[]);
        assert!(
            md.contains("(4 tracklet(s) at a time on the 16 cores)"),
            "{md}"
        );
        assert!(md.contains("| KF-147 | – | – | – | – | – | – |"), "{md}");
        assert!(md.contains("| λcomp = 0 | not run | not run |"), "{md}");
        assert!(md.contains("| previous | – | – | – |\n"), "{md}");
        assert!(
            md.contains("Stage breakdown not measured in this job.\n"),
            "{md}"
        );
    }
}
