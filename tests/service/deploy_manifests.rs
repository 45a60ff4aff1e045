//! The packaging files parse and agree with each other: every deploy/ YAML document is valid
//! (parsed by python3's yaml module; skipped when it is missing), the Deployment's probes and
//! ports match the server's routes, and its grace period outlasts the drain.

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

use crate::support::shared_blocking;

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn yaml_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let p = entry.unwrap().path();
        if p.is_dir() {
            yaml_files(&p, out);
        } else if p.extension().is_some_and(|e| e == "yaml" || e == "yml") {
            out.push(p);
        }
    }
}

/// Every document of a YAML file as JSON, or None when python3 + yaml are not available.
fn parse_yaml(path: &Path) -> Option<Vec<Value>> {
    let script =
        "import sys, json, yaml\nprint(json.dumps(list(yaml.safe_load_all(open(sys.argv[1])))))";
    let out = Command::new("python3")
        .args(["-c", script])
        .arg(path)
        .output()
        .ok()?;
    let stderr = String::from_utf8_lossy(&out.stderr);
    if stderr.contains("No module named 'yaml'") {
        return None;
    }
    assert!(
        out.status.success(),
        "{} does not parse: {stderr}",
        path.display()
    );
    Some(serde_json::from_slice(&out.stdout).unwrap())
}

fn env_ms(container: &Value, name: &str) -> f64 {
    container["env"]
        .as_array()
        .unwrap()
        .iter()
        .find(|e| e["name"] == name)
        .and_then(|e| e["value"].as_str())
        .unwrap_or_else(|| panic!("{name} not set"))
        .parse()
        .unwrap()
}

#[test]
fn deploy_manifests_parse_and_agree() {
    let _cores = shared_blocking();
    let mut files = Vec::new();
    yaml_files(&repo().join("deploy"), &mut files);
    files.sort();
    assert!(files.len() >= 7, "{files:?}");
    let mut docs = Vec::new();
    for f in &files {
        let Some(d) = parse_yaml(f) else {
            println!("python3 yaml module not available; skipping the YAML checks");
            return;
        };
        docs.extend(d);
    }
    let kinds: Vec<&str> = docs.iter().filter_map(|d| d["kind"].as_str()).collect();
    for kind in [
        "Deployment",
        "Service",
        "HorizontalPodAutoscaler",
        "PodDisruptionBudget",
        "DestinationRule",
    ] {
        assert!(kinds.contains(&kind), "no {kind} in {kinds:?}");
    }
    let headless = docs
        .iter()
        .filter(|d| d["kind"] == "Service")
        .any(|d| d["spec"]["clusterIP"] == "None");
    assert!(headless, "a headless Service");
    let rule = docs
        .iter()
        .find(|d| d["kind"] == "DestinationRule")
        .unwrap();
    assert_eq!(
        rule["spec"]["trafficPolicy"]["loadBalancer"]["consistentHash"]["httpHeaderName"],
        "x-session-id"
    );
    let envoy = std::fs::read_to_string(repo().join("deploy/envoy/envoy-ring-hash.yaml")).unwrap();
    assert!(envoy.contains("RING_HASH") && envoy.contains("header_name: x-session-id"));

    let deploy = docs
        .iter()
        .find(|d| d["kind"] == "Deployment" && d["metadata"]["name"] == "bevtrack")
        .unwrap();
    let pod = &deploy["spec"]["template"]["spec"];
    let c = &pod["containers"][0];
    assert_eq!(c["readinessProbe"]["httpGet"]["path"], "/readyz");
    assert_eq!(c["livenessProbe"]["httpGet"]["path"], "/livez");
    let ports: Vec<i64> = c["ports"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["containerPort"].as_i64().unwrap())
        .collect();
    assert_eq!(ports, [50051, 8080]);
    let drain_ms = env_ms(c, "BEVTRACK_DRAIN_DELAY_MS") + env_ms(c, "BEVTRACK_SHUTDOWN_GRACE_MS");
    let grace_s = pod["terminationGracePeriodSeconds"].as_f64().unwrap();
    let pre_stop_s: f64 = c["lifecycle"]["preStop"]["exec"]["command"][1]
        .as_str()
        .unwrap()
        .parse()
        .unwrap();
    assert!(
        grace_s * 1000.0 > drain_ms + pre_stop_s * 1000.0,
        "grace {grace_s} s must outlast preStop {pre_stop_s} s + drain {drain_ms} ms"
    );
    assert_eq!(pod["securityContext"]["runAsNonRoot"], true);

    // The replicas' state store is the Redis Service of redis.yaml.
    let store = c["env"]
        .as_array()
        .unwrap()
        .iter()
        .find(|e| e["name"] == "BEVTRACK_STATE_STORE")
        .and_then(|e| e["value"].as_str())
        .expect("BEVTRACK_STATE_STORE set");
    let redis = docs
        .iter()
        .find(|d| d["kind"] == "Service" && d["metadata"]["name"] == "bevtrack-state")
        .expect("the state store's Service");
    let port = redis["spec"]["ports"][0]["port"].as_i64().unwrap();
    assert_eq!(store, format!("redis://bevtrack-state:{port}/0"));
}

#[test]
fn dockerfile_is_multi_stage_non_root_with_a_health_check() {
    let _cores = shared_blocking();
    let text = std::fs::read_to_string(repo().join("Dockerfile")).unwrap();
    let stages = text.lines().filter(|l| l.starts_with("FROM ")).count();
    assert_eq!(stages, 2, "builder + runtime");
    assert!(text.contains("AS builder") && text.contains("debian:bookworm-slim"));
    assert!(text.contains("scripts/fetch-ort.sh"));
    assert!(
        text.lines()
            .any(|l| l.starts_with("USER ") && !l.contains("root"))
    );
    assert!(text.contains("HEALTHCHECK") && text.contains("/livez"));
    // The learned tracker (the default) finds the baked-in models through BEVTRACK_MODELS.
    assert!(text.contains("BEVTRACK_MODELS=/opt/bevtrack/models"));
    let ignore = std::fs::read_to_string(repo().join(".dockerignore")).unwrap();
    assert!(ignore.lines().any(|l| l.trim() == "target/"));
}
