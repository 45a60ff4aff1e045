//! Fleet evaluation by scene (`eval --server … --group-by-scene`): one multi-target session
//! per scene, whose frames are streamed once with every tracklet of the scene as a target.
//! A tracklet joins on its first annotated frame, sits out the frames it is not annotated in
//! (`hold_targets`), and leaves after its last, so each target sees exactly the frames the
//! per-tracklet run gives its session, with the same seed and settings: the records equal the
//! local evaluator's, frame for frame.

use std::collections::{BTreeSet, HashMap};
use std::sync::Arc;
use std::time::Instant;

use indicatif::ProgressBar;

use super::connect::Fleet;
use super::eval::{
    Answer, Failure, FleetOptions, MAX_FAILOVERS, Stream, elapsed_ms, fail_over, load, open_start,
    packed, send_frame, step_result,
};
use crate::config::cli_name;
use crate::error::{Error, Result};
use crate::eval::runner::TrackletRecords;
use crate::eval::{FrameRecord, PointSource, tracklet_seed};
use crate::geometry::PointCloud;
use crate::kitti::{Tracklet, TrackletFrame};
use crate::server::grpc::box_to_proto;
use crate::server::proto;

/// Streams every scene once, its tracklets as the targets of one session, and returns the
/// records sorted as the local evaluator sorts them.
pub async fn evaluate_by_scene<S>(
    fleet: &Fleet,
    source: Arc<S>,
    tracklets: &[Tracklet],
    options: &FleetOptions,
) -> Result<Vec<FrameRecord>>
where
    S: PointSource + Send + 'static,
{
    super::eval::check_options(options)?;
    let mut scenes: Vec<Vec<&Tracklet>> = Vec::new();
    let mut at: HashMap<u32, usize> = HashMap::new();
    for t in tracklets.iter().filter(|t| !t.frames.is_empty()) {
        let i = *at.entry(t.scene).or_insert_with(|| {
            scenes.push(Vec::new());
            scenes.len() - 1
        });
        scenes[i].push(t);
    }
    super::eval::all_records(scenes, tracklets, options, |scene, progress| {
        let source = source.clone();
        async move { track_scene(fleet, source, scene, options, &progress).await }
    })
    .await
}

/// A scene's tracklets and the frames any of them is annotated in.
struct Plan<'a> {
    scene: u32,
    tracklets: Vec<&'a Tracklet>,
    frames: Vec<u32>,
}

impl<'a> Plan<'a> {
    fn new(tracklets: Vec<&'a Tracklet>) -> Plan<'a> {
        let frames: BTreeSet<u32> = tracklets
            .iter()
            .flat_map(|t| t.frames.iter().map(|f| f.frame))
            .collect();
        Plan {
            scene: tracklets.first().map_or(0, |t| t.scene),
            tracklets,
            frames: frames.into_iter().collect(),
        }
    }

    fn first(&self, t: usize) -> u32 {
        self.tracklets[t].frames[0].frame
    }

    fn last(&self, t: usize) -> u32 {
        self.tracklets[t].frames[self.tracklets[t].frames.len() - 1].frame
    }

    fn gt(&self, t: usize, frame: u32) -> Option<&'a TrackletFrame> {
        let frames = &self.tracklets[t].frames;
        frames
            .binary_search_by_key(&frame, |f| f.frame)
            .ok()
            .map(|i| &frames[i])
    }
}

fn target_id(t: &Tracklet) -> String {
    t.track_id.to_string()
}

/// The target of tracklet `t` as it joins: the per-tracklet session's start, as a target.
fn join(t: &Tracklet, first: &TrackletFrame, options: &FleetOptions) -> proto::Target {
    let run = &options.run;
    let candidates = options.tracker.candidates as u32;
    proto::Target {
        target_id: target_id(t),
        object_class: t.class.as_str().to_string(),
        init_box: Some(box_to_proto(&first.bbox)),
        seed: Some(tracklet_seed(run.seed, t.scene, t.track_id)),
        top_k: Some(if run.best_proposal { candidates } else { 0 }),
        search: Some(cli_name(&options.tracker.search)),
        candidates: Some(candidates),
        aggregation: Some(cli_name(&options.tracker.aggregation)),
        scorer: Some(cli_name(&options.tracker.scorer)),
        reacquire: options.reacquire.map(|m| cli_name(&m)),
    }
}

/// What happens to each tracklet on one frame.
#[derive(Default)]
struct FrameChanges {
    joins: Vec<usize>,
    steps: Vec<usize>,
    holds: Vec<usize>,
    leaves: Vec<usize>,
}

fn changes(plan: &Plan<'_>, frame: u32, live: &[bool]) -> FrameChanges {
    let mut c = FrameChanges::default();
    for (t, &is_live) in live.iter().enumerate() {
        if plan.first(t) == frame {
            c.joins.push(t);
        } else if is_live && plan.last(t) < frame {
            c.leaves.push(t);
        } else if is_live {
            match plan.gt(t, frame) {
                Some(_) => c.steps.push(t),
                None => c.holds.push(t),
            }
        }
    }
    c
}

async fn track_scene<S: PointSource + Send + 'static>(
    fleet: &Fleet,
    source: Arc<S>,
    tracklets: Vec<&Tracklet>,
    options: &FleetOptions,
    progress: &ProgressBar,
) -> Result<Vec<FrameRecord>> {
    let plan = Plan::new(tracklets);
    let key = format!("scene-{}", plan.scene);
    let session_id = format!("{}{key}", options.session_prefix);
    let routes = fleet.routes(&key);
    let mut at = 0;
    let mut ledger = Ledger::new(&plan);
    // Every frame sent after the start, by seq - 1, without its points: what a session
    // resumed behind the client needs again.
    let mut sent: Vec<(u32, proto::Frame)> = Vec::with_capacity(plan.frames.len());
    let mut stream: Option<Stream> = None;
    let mut failovers = 0;
    for &frame_no in &plan.frames {
        let c = changes(&plan, frame_no, &ledger.live);
        let points = load(&source, plan.scene, frame_no).await?;
        ledger.fail_departed(&plan, frame_no, &points);
        let joins: Vec<proto::Target> = c
            .joins
            .iter()
            .map(|&t| join(plan.tracklets[t], &plan.tracklets[t].frames[0], options))
            .collect();
        let started = Instant::now();
        let reply = match stream.as_mut() {
            None => {
                let start = proto::Start {
                    session_id: session_id.clone(),
                    init_points: Some(packed(&points)),
                    targets: joins,
                    multi_target: true,
                    ..Default::default()
                };
                let (opened, reply) = open_start(fleet, &routes, &mut at, start).await?;
                stream = Some(opened);
                reply
            }
            Some(open) => {
                let frame = scene_frame(&plan, &c, joins, sent.len() as u64 + 1, frame_no, options);
                sent.push((frame_no, frame.clone()));
                let frame = proto::Frame {
                    points: Some(packed(&points)),
                    ..frame
                };
                let what = format!("scene {} frame {frame_no}", plan.scene);
                match send_frame(open, frame, &what).await {
                    Ok((reply, _)) => reply,
                    Err(Failure::Stream(e)) if failovers < MAX_FAILOVERS => {
                        failovers += 1;
                        let ctx = Resume {
                            fleet,
                            source: &source,
                            plan: &plan,
                            session_id: &session_id,
                            sent: &sent,
                        };
                        let (resumed, reply) = ctx.resume(&routes, &mut at, e).await?;
                        stream = Some(resumed);
                        reply
                    }
                    Err(f) => return Err(f.into_error()),
                }
            }
        };
        let latency_ms = elapsed_ms(started);
        for &t in &c.leaves {
            ledger.live[t] = false;
        }
        let answer = Answered {
            frame_no,
            points: &points,
            reply: &reply,
            latency_ms,
        };
        ledger.record(&plan, &answer, options, progress);
        if let Some(&refused) = c.joins.iter().find(|&&t| !ledger.live[t]) {
            let why = reply
                .targets
                .iter()
                .find(|l| l.target_id == target_id(plan.tracklets[refused]))
                .and_then(|l| l.error.as_ref())
                .map_or("no answer for it".to_string(), |e| e.message.clone());
            return Err(Error::Server(format!(
                "session {session_id:?} refused tracklet {} of scene {}: {why}",
                plan.tracklets[refused].track_id, plan.scene
            )));
        }
    }
    if let Some(mut open) = stream {
        open.close().await;
    }
    Ok(ledger.finish())
}

/// A scene's frame after the start (its points added when sent): the seq, the targets that
/// join, leave and sit it out, and their oracle boxes.
fn scene_frame(
    plan: &Plan<'_>,
    c: &FrameChanges,
    joins: Vec<proto::Target>,
    seq: u64,
    frame_no: u32,
    options: &FleetOptions,
) -> proto::Frame {
    let ids = |ts: &[usize]| ts.iter().map(|&t| target_id(plan.tracklets[t])).collect();
    proto::Frame {
        seq,
        timestamp_us: i64::from(frame_no) * 100_000,
        points: None,
        add_targets: joins,
        drop_targets: ids(&c.leaves),
        hold_targets: ids(&c.holds),
        target_oracles: oracles(plan, &c.steps, frame_no, options.run.oracle),
        ..Default::default()
    }
}

/// One frame's answer, as the ledger records it.
struct Answered<'r> {
    frame_no: u32,
    points: &'r PointCloud,
    reply: &'r proto::TrackResponse,
    latency_ms: f64,
}

/// Each tracklet's records and where its target stands in the session.
struct Ledger<'a> {
    by_id: HashMap<String, usize>,
    live: Vec<bool>,
    /// Why a tracklet's target left the session before its last frame (its step failed).
    left: Vec<Option<String>>,
    records: Vec<Option<TrackletRecords<'a>>>,
}

impl<'a> Ledger<'a> {
    fn new(plan: &Plan<'a>) -> Ledger<'a> {
        let n = plan.tracklets.len();
        Ledger {
            by_id: plan
                .tracklets
                .iter()
                .enumerate()
                .map(|(i, t)| (target_id(t), i))
                .collect(),
            live: vec![false; n],
            left: vec![None; n],
            records: (0..n).map(|_| None).collect(),
        }
    }

    /// A target that left after a failed step fails its later frames alike.
    fn fail_departed(&mut self, plan: &Plan<'a>, frame_no: u32, points: &PointCloud) {
        for (t, why) in self.left.iter().enumerate() {
            if let (Some(why), Some(gt), Some(rec)) =
                (why, plan.gt(t, frame_no), self.records[t].as_mut())
            {
                rec.frame(gt, points, Err(why.clone()), 0.0);
            }
        }
    }

    /// Each line of the answer: a target that joined starts its tracklet's records, one that
    /// stepped adds its frame (a failed step is a failed frame, as locally).
    fn record(
        &mut self,
        plan: &Plan<'a>,
        answer: &Answered<'_>,
        options: &FleetOptions,
        progress: &'a ProgressBar,
    ) {
        for line in &answer.reply.targets {
            let Some(&t) = self.by_id.get(&line.target_id) else {
                continue;
            };
            let tracklet = plan.tracklets[t];
            if line.joined {
                self.live[t] = true;
                self.records[t] = Some(TrackletRecords::start(
                    tracklet,
                    &tracklet.frames[0],
                    answer.points,
                    answer.latency_ms,
                    options.run.best_proposal,
                    progress,
                ));
                continue;
            }
            let (Some(gt), Some(rec)) = (plan.gt(t, answer.frame_no), self.records[t].as_mut())
            else {
                continue;
            };
            let result = match &line.error {
                Some(e) => {
                    if e.code == tonic::Code::Internal as i32 {
                        // The target has left the session: its later frames fail alike.
                        self.live[t] = false;
                        self.left[t] = Some(e.message.clone());
                    }
                    Err(e.message.clone())
                }
                None => step_result(Answer::from(line), options.run.best_proposal),
            };
            rec.frame(gt, answer.points, result, answer.latency_ms);
        }
    }

    fn finish(self) -> Vec<FrameRecord> {
        self.records
            .into_iter()
            .flatten()
            .flat_map(TrackletRecords::finish)
            .collect()
    }
}

/// The oracle boxes of the targets that step on `frame`, when the run asks for them.
fn oracles(plan: &Plan<'_>, steps: &[usize], frame: u32, oracle: bool) -> Vec<proto::TargetOracle> {
    if !oracle {
        return Vec::new();
    }
    steps
        .iter()
        .filter_map(|&t| {
            let gt = plan.gt(t, frame)?;
            Some(proto::TargetOracle {
                target_id: target_id(plan.tracklets[t]),
                oracle_box: Some(box_to_proto(&gt.bbox)),
            })
        })
        .collect()
}

/// What resuming a scene's session elsewhere needs.
struct Resume<'a, S> {
    fleet: &'a Fleet,
    source: &'a Arc<S>,
    plan: &'a Plan<'a>,
    session_id: &'a str,
    sent: &'a [(u32, proto::Frame)],
}

impl<S: PointSource + Send + 'static> Resume<'_, S> {
    /// Resumes the session on the next server and brings it to the last frame sent: the
    /// answer of that frame.
    async fn resume(
        &self,
        routes: &[&super::connect::ServerHandle],
        at: &mut usize,
        cause: Error,
    ) -> Result<(Stream, proto::TrackResponse)> {
        let (mut stream, last) = fail_over(self.fleet, routes, at, self.session_id, cause).await?;
        let seq = self.sent.len() as u64;
        if last.seq > seq {
            return Err(Error::Server(format!(
                "session {:?} resumed at seq {}, past the {seq} sent",
                self.session_id, last.seq
            )));
        }
        let mut reply = last;
        // The store may be behind (it was unreachable): send again what it lacks.
        for (frame_no, frame) in &self.sent[reply.seq as usize..] {
            let points = load(self.source, self.plan.scene, *frame_no).await?;
            let frame = proto::Frame {
                points: Some(packed(&points)),
                ..frame.clone()
            };
            let what = format!("scene {} frame {frame_no}", self.plan.scene);
            reply = send_frame(&mut stream, frame, &what)
                .await
                .map(|(r, _)| r)
                .map_err(Failure::into_error)?;
        }
        Ok((stream, reply))
    }
}
