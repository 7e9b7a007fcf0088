//! `rhands bench relight --json` at the tiny preset: every stage is reported, finite and positive,
//! the end-to-end total is at least its largest stage, and bad input is a clean one-line error.
//! No timing thresholds (timings depend on the machine and its load).

mod common;

use common::{assert_clean_failure, rhands};
use serde_json::Value;

const STUDENT: [&str; 9] = [
    "pose_ms",
    "grid_ms",
    "joint_ms",
    "uv_points_ms",
    "visibility_ms",
    "uv_features_ms",
    "decoder_ms",
    "plan_ms",
    "march_ms",
];

/// The built-in studio map.
fn env_map() -> String {
    rh_core::assets::require("envmaps/studio.hdr").unwrap().to_string_lossy().into_owned()
}

fn ms(v: &Value, section: &str, key: &str) -> f64 {
    v[section][key].as_f64().unwrap_or_else(|| panic!("{section}.{key} missing in {v}"))
}

#[test]
fn bench_relight_json_has_every_stage() {
    let env = env_map();
    let out = rhands(&[
        "bench",
        "relight",
        "--preset",
        "tiny",
        // One timed frame: its medians are that frame's times, so the frame's wall time bounds the
        // sum of its stages exactly (medians of several frames need not add up).
        "--frames",
        "1",
        "--warmup",
        "1",
        "--teacher-frames",
        "1",
        "--dram-frames",
        "1",
        "--env",
        &env,
        "--json",
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout).unwrap();
    assert_eq!(text.trim().lines().count(), 1, "one JSON object and nothing else on stdout: {text}");
    let v: Value = serde_json::from_str(&text).unwrap();
    assert_eq!(v["preset"], "tiny");
    assert!(["fp32", "bf16"].contains(&v["precision"].as_str().unwrap()));
    // The machine is named with its vector units, which decide the precision `auto` picks.
    let units = v["machine"]["vector_units"].as_array().unwrap();
    let has = |u: &str| units.iter().any(|x| x == u);
    if v["device"] == "cpu" {
        assert_eq!(v["precision"] == "bf16", has("AMX-BF16") || has("AVX-512-BF16"), "{units:?}");
    }
    assert!(v["machine"]["cpu"].as_str().unwrap().ends_with(')'));
    assert_eq!(v["lights"], 32, "tiny: 4 × 8 environment lights");
    for section in ["one_hand", "two_hands"] {
        let mut largest = 0.0f64;
        for key in STUDENT {
            let t = ms(&v, section, key);
            assert!(t.is_finite() && t > 0.0, "{section}.{key} = {t}");
            largest = largest.max(t);
        }
        let total = ms(&v, section, "total_ms");
        assert!(total.is_finite() && total >= largest, "{section}: total {total} < largest stage {largest}");
        let scope = ms(&v, section, "without_pose_grid_ms");
        assert!(scope > 0.0 && scope < total, "{section}: {scope} vs {total}");
        let dram = ms(&v, &format!("dram_{section}"), "total_ms");
        assert!(dram.is_finite() && dram > 0.0);
    }
    for key in ["shadows_ms", "network_ms", "plan_ms", "march_ms"] {
        let t = ms(&v, "teacher", key);
        assert!(t.is_finite() && t > 0.0, "teacher.{key} = {t}");
    }
    let teacher = ms(&v, "teacher", "total_ms");
    assert!(teacher >= ms(&v, "teacher", "network_ms"));
    let speedup = v["speedup"].as_f64().unwrap();
    assert!((speedup - teacher / ms(&v, "one_hand", "total_ms")).abs() < 1e-6 * speedup.max(1.0));
    assert!(ms(&v, "grid_variants", "neither_ms") > 0.0);
    // The frame runs on frozen inference weights; the per-call weight norm is the what-if.
    assert_eq!(v["decoder_variants"]["frozen"], true);
    assert!(ms(&v, "decoder_variants", "unfrozen_ms") > 0.0);
}

#[test]
fn bench_relight_rejects_bad_input() {
    let out = rhands(&["bench", "relight", "--preset", "huge", "--frames", "1", "--json"]);
    assert_clean_failure(&out, "huge");
    assert_eq!(String::from_utf8_lossy(&out.stderr).trim().lines().count(), 1, "one-line error");
    assert!(out.stdout.is_empty());
    let out = rhands(&["bench", "relight", "--preset", "tiny", "--env", "/nonexistent/map.hdr", "--json"]);
    assert_clean_failure(&out, "map.hdr");
    assert_clean_failure(&rhands(&["bench", "relight", "--hands", "3"]), "hands");
}
