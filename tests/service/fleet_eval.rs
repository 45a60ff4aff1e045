//! Fleet evaluation against two real in-process servers on port 0: `bevtrack eval --server A,B`
//! writes the same frames.jsonl (latency aside) and summary as the local evaluator, with the
//! tracker settings, seed, oracle and best proposal carried per session; an unreachable server
//! is a clear error.

use std::path::Path;
use std::process::{Command, Output};

use crate::support::{self, TestServer, shared, test_settings};
use bevtrack::eval::FrameRecord;
use bevtrack::geometry::{Box3, PointCloud};
use bevtrack::kitti::{Calib, LabelRow, ObjectClass, layout, write_label_file, write_velodyne};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::Value;

const SCENE: u32 = 19; // a test-split scene
const FRAMES: u32 = 6;

/// Three cars driving through scene 19, sampled as points on their boxes over a ground plane.
fn write_dataset(root: &Path) {
    write_dataset_of(root, FRAMES);
}

/// [`write_dataset`] with `frames` frames.
pub(crate) fn write_dataset_of(root: &Path, frames: u32) {
    write_scene(root, SCENE, frames, |_, _| true);
}

/// Scene `scene` of [`write_dataset`], with each car annotated only in the frames where
/// `annotated(track_id, frame)` holds (its points stay in every frame).
fn write_scene(root: &Path, scene: u32, frames: u32, annotated: impl Fn(i64, u32) -> bool) {
    let calib = Calib::kitti_default();
    calib.write(&layout::calib_path(root, scene)).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(3 + u64::from(scene));
    let mut rows = Vec::new();
    for k in 0..frames {
        let t = f64::from(k);
        let cars = [
            (
                1,
                Box3::new([9.0 + 0.8 * t, 3.0, -0.93], [4.2, 1.8, 1.6], 0.05),
            ),
            (
                2,
                Box3::new([14.0, -9.0 + 0.6 * t, -0.98], [3.9, 1.7, 1.5], 1.57),
            ),
            (
                5,
                Box3::new([-12.0 + 0.5 * t, -4.0, -0.9], [4.0, 1.7, 1.5], 0.0),
            ),
        ];
        let mut points: Vec<[f32; 4]> = (0..1500)
            .map(|_| {
                let (x, y) = (rng.random_range(-30.0..30.0), rng.random_range(-30.0..30.0));
                [x, y, -1.73, 0.1]
            })
            .collect();
        for (track_id, b) in cars {
            for _ in 0..300 {
                let q = [
                    rng.random_range(-0.5..0.5) * b.l,
                    rng.random_range(-0.5..0.5) * b.w,
                    rng.random_range(-0.5..0.5) * b.h,
                ];
                let p = b.to_world(q);
                points.push([p[0] as f32, p[1] as f32, p[2] as f32, 0.4]);
            }
            if !annotated(track_id, k) {
                continue;
            }
            let (xyz, rotation_y) = calib.box_to_label_pose(&b, true);
            rows.push(LabelRow {
                frame: k,
                track_id,
                class: ObjectClass::Car,
                truncated: 0.0,
                occluded: 0,
                alpha: 0.0,
                bbox2d: [100.0, 120.0, 200.0, 180.0],
                h: b.h,
                w: b.w,
                l: b.l,
                x: xyz[0],
                y: xyz[1],
                z: xyz[2],
                rotation_y,
                score: None,
            });
        }
        write_velodyne(
            &layout::velodyne_path(root, scene, k),
            &PointCloud::new(points),
        )
        .unwrap();
    }
    write_label_file(&layout::label_path(root, scene), &rows).unwrap();
}

pub(crate) fn bevtrack(args: &[String]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_bevtrack"))
        .args(args)
        .env("BEVTRACK_LOG", "warn")
        .output()
        .expect("run the bevtrack binary")
}

pub(crate) fn eval_args(data: &Path, out: &Path, extra: &[&str]) -> Vec<String> {
    let mut args: Vec<String> = [
        "eval",
        "--data",
        data.to_str().unwrap(),
        "--split",
        "test",
        "--class",
        "Car",
        "--seed",
        "5",
        "--out",
        out.to_str().unwrap(),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    args.extend(extra.iter().map(|s| s.to_string()));
    args
}

/// Runs the binary off the async runtime, so the in-process servers keep serving meanwhile.
async fn run(args: Vec<String>) -> Output {
    tokio::task::spawn_blocking(move || bevtrack(&args))
        .await
        .unwrap()
}

fn assert_ok(out: &Output) {
    assert!(
        out.status.success(),
        "bevtrack failed: {}\n{}",
        String::from_utf8_lossy(&out.stderr),
        String::from_utf8_lossy(&out.stdout)
    );
}

pub(crate) fn records(dir: &Path) -> Vec<FrameRecord> {
    let mut r = bevtrack::eval::report::read_frames(&dir.join("frames.jsonl")).unwrap();
    for rec in &mut r {
        rec.latency_ms = 0.0;
    }
    r
}

/// summary.json without what depends on wall time or the command line.
pub(crate) fn summary(dir: &Path) -> Value {
    let text = std::fs::read_to_string(dir.join("summary.json")).unwrap();
    let mut v: Value = serde_json::from_str(&text).unwrap();
    let obj = v.as_object_mut().unwrap();
    obj.remove("fps");
    obj.remove("command");
    for (_, class) in obj["classes"].as_object_mut().unwrap() {
        class.as_object_mut().unwrap().remove("fps");
    }
    v
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fleet_eval_over_two_servers_equals_the_local_evaluator() {
    let _cores = shared().await;
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("kitti");
    write_dataset(&data);
    let (a, b) = (
        TestServer::start(test_settings()).await,
        TestServer::start(test_settings()).await,
    );
    a.wait_ready().await;
    b.wait_ready().await;
    let servers = format!("{},http://{}", a.grpc, b.grpc);

    // The servers run kalman / 147 / all; each run asks for other settings per session.
    let settings: [&[&str]; 2] = [
        &[
            "--search",
            "kalman",
            "--candidates",
            "48",
            "--best-proposal",
        ],
        &[
            "--search",
            "particle",
            "--candidates",
            "32",
            "--aggregation",
            "first-and-previous",
            "--oracle",
        ],
    ];
    for (i, extra) in settings.iter().enumerate() {
        let local = dir.path().join(format!("local{i}"));
        let fleet = dir.path().join(format!("fleet{i}"));
        assert_ok(&run(eval_args(&data, &local, extra)).await);
        let mut remote = extra.to_vec();
        remote.extend_from_slice(&["--server", &servers, "--concurrency", "3"]);
        assert_ok(&run(eval_args(&data, &fleet, &remote)).await);

        let (l, f) = (records(&local), records(&fleet));
        assert_eq!(l.len(), 3 * FRAMES as usize);
        assert!(l.iter().all(|r| r.error.is_none()), "{l:?}");
        assert_eq!(
            l, f,
            "settings {extra:?}: fleet records differ from local ones"
        );
        assert_eq!(summary(&local), summary(&fleet));
        for file in ["summary.md", "success.svg", "precision.svg"] {
            assert!(fleet.join(file).is_file(), "{file} missing");
        }
        let jsonl = std::fs::read_to_string(fleet.join("frames.jsonl")).unwrap();
        let first: Value = serde_json::from_str(jsonl.lines().nth(1).unwrap()).unwrap();
        assert!(
            first["latency_ms"].as_f64().unwrap() > 0.0,
            "round trip recorded"
        );
    }

    // Both servers took sessions (three tracklets hashed over two URLs, several runs' worth),
    // and every session was closed at the end of its tracklet.
    let http = reqwest::Client::new();
    let mut started = 0.0;
    for s in [&a, &b] {
        let text = http
            .get(s.url("/metrics"))
            .send()
            .await
            .unwrap()
            .text()
            .await
            .unwrap();
        let n = support::metric(&text, "bevtrack_sessions_started_total");
        assert_eq!(
            support::metric(&text, "bevtrack_sessions_active"),
            0.0,
            "sessions left open on {}",
            s.grpc
        );
        started += n;
    }
    assert!(started >= 6.0, "{started} sessions started");
    a.shutdown().await;
    b.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fleet_eval_by_scene_streams_each_scene_once_and_equals_the_local_evaluator() {
    let _cores = shared().await;
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("kitti");
    // Scene 19: car 1 throughout, car 2 from frame 2 with frame 4 unannotated (it sits that
    // frame out), car 5 gone after frame 3. Scene 20 (also of the test split): all three.
    write_scene(&data, SCENE, 8, |track, k| match track {
        2 => k >= 2 && k != 4,
        5 => k <= 3,
        _ => true,
    });
    write_scene(&data, 20, 5, |_, _| true);
    let server = TestServer::start(test_settings()).await;
    server.wait_ready().await;
    let url = format!("http://{}", server.grpc);
    for extra in [
        &[
            "--search",
            "kalman",
            "--candidates",
            "48",
            "--best-proposal",
        ][..],
        &["--search", "particle", "--candidates", "32", "--oracle"][..],
    ] {
        let local = dir.path().join("local");
        let by_scene = dir.path().join("by-scene");
        assert_ok(&run(eval_args(&data, &local, extra)).await);
        let mut remote = extra.to_vec();
        remote.extend_from_slice(&["--server", &url, "--group-by-scene"]);
        let out = run(eval_args(&data, &by_scene, &remote)).await;
        assert_ok(&out);
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            stdout.contains("6 tracklets of 2 scenes") && stdout.contains("one session per scene"),
            "{stdout}"
        );
        let (l, f) = (records(&local), records(&by_scene));
        // 8 + 5 (car 2, one frame unannotated) + 4 in scene 19; 3 × 5 in scene 20.
        assert_eq!(l.len(), 8 + 5 + 4 + 15);
        assert!(l.iter().all(|r| r.error.is_none()), "{l:?}");
        assert_eq!(
            l, f,
            "settings {extra:?}: by-scene records differ from local ones"
        );
        assert_eq!(summary(&local), summary(&by_scene));
    }
    let text = server.metrics_text().await;
    // One session per scene and run, all closed.
    assert_eq!(
        support::metric(&text, "bevtrack_sessions_started_total"),
        4.0
    );
    assert_eq!(support::metric(&text, "bevtrack_sessions_active"), 0.0);
    server.shutdown().await;
}

#[tokio::test]
async fn an_unreachable_server_is_a_clear_error() {
    let _cores = shared().await;
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("kitti");
    write_dataset(&data);
    // Port 0 refuses every connection; a bound-then-dropped port could be taken meanwhile by a
    // server of another test in this binary, which made this test pass the eval.
    let port = 0;
    let out = dir.path().join("out");
    let url = format!("127.0.0.1:{port}");
    let r = run(eval_args(
        &data,
        &out,
        &["--server", &url, "--connect-timeout", "2"],
    ))
    .await;
    assert!(!r.status.success());
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert!(
        stderr.contains(&format!("cannot connect to http://{url}")),
        "{stderr}"
    );
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(!out.exists(), "nothing written when no server answers");
}
