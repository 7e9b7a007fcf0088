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
        // Rays per second of the visibility stage follow from its rays and its time.
        let rays = v[section]["visibility_rays"].as_f64().unwrap();
        let rate = ms(&v, section, "visibility_rays_per_s");
        let want = rays / (ms(&v, section, "visibility_ms") / 1e3);
        assert!(rays > 0.0 && (rate - want).abs() < 1e-6 * want, "{section}: {rate} rays/s vs {rays} rays");
        // The default student has this machine's decoder (fast on every CPU); the other
        // decoder is timed on the same frames, under its own key.
        let decoder = v[section]["decoder"].as_str().unwrap();
        assert_eq!(decoder == "fast", v["device"] == "cpu", "{decoder}");
        let other = if decoder == "fast" { "paper" } else { "fast" };
        let key = format!("{section}_{other}_decoder");
        assert_eq!(v[&key]["decoder"], other, "{key}");
        for stage in ["decoder_ms", "total_ms"] {
            let t = ms(&v, &key, stage);
            assert!(t.is_finite() && t > 0.0, "{key}.{stage} = {t}");
        }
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
    // On a CPU inference runs channels-last.
    assert_eq!(v["decoder_variants"]["concat_channels_last"], true);
    assert!(ms(&v, "decoder_variants", "nchw_ms") > 0.0);

    // The PyTorch twin ran (the test setup installs the pinned wheel) and computed the same
    // networks: the same libtorch, weights and layouts give the same outputs to rounding.
    let twin = &v["twin"];
    assert!(twin["skipped"].is_null(), "twin skipped: {twin}");
    for key in [
        "decoder_rel_diff",
        "decoder_step_rel_diff",
        "decoder_step_grad_rel_diff",
        "unet_rel_diff",
        "unet_step_rel_diff",
        "unet_step_grad_rel_diff",
    ] {
        let d = ms(twin, "pytorch", key);
        assert!(d <= 1e-4, "pytorch.{key} = {d}");
    }
    for key in ["decoder", "decoder_step", "unet_forward", "unet_step", "gemm"] {
        let r = ms(twin, "rhands_over_pytorch", key);
        let (a, b) = (ms(twin, "rhands", &format!("{key}_ms")), ms(twin, "pytorch", &format!("{key}_ms")));
        assert!(r.is_finite() && r > 0.0 && (r - a / b).abs() < 1e-9 * r, "{key}: {r} vs {a} / {b}");
    }
    // FLOPs of the tiny decoder from its layer shapes (76 → 256 → 256 → ×2 → 128 → 128 → 64 → 64
    // → 32 → 6S at 8² then 16²), and the GEMM's rate from its time.
    let gflop = twin["decoder_gflop"].as_f64().unwrap();
    let chans = [76.0, 256.0, 256.0, 128.0, 128.0, 64.0, 64.0, 32.0];
    let out = v["slab"].as_f64().unwrap();
    let uv = v["student_uv"].as_f64().unwrap();
    assert!(gflop > 0.0 && gflop.is_finite());
    let first = 2.0 * chans[0] * chans[1] * 9.0 * uv * uv / 1e9;
    assert!(gflop > first && out >= uv, "{gflop} GFLOP ≥ the first layer's {first}");
    let g = ms(twin, "rhands", "gemm_gflops");
    let n = 2048f64;
    assert!((g - 2.0 * n.powi(3) / (ms(twin, "rhands", "gemm_ms") * 1e-3) / 1e9).abs() < 1e-6 * g);
    // The decoder's rate in the frame: the same FLOPs over the first case's median decoding time.
    let case = twin["frame_case"].as_str().unwrap();
    let in_frame = v[case]["decoder_ms"].as_f64().unwrap();
    assert_eq!(twin["frame_decoder_ms"].as_f64(), Some(in_frame));
    let rate = twin["frame_decoder_gflops"].as_f64().unwrap();
    assert!((rate - gflop / (in_frame * 1e-3)).abs() < 1e-9 * rate, "{rate} GFLOP/s in the frame");
    let over = twin["frame_decoder_gflops_over_gemm"].as_f64().unwrap();
    assert!((over - rate / g).abs() < 1e-9 * over, "{over}");
}

#[test]
fn bench_relight_without_the_twin_says_so() {
    let env = env_map();
    // One student frame, nothing else.
    let args = |extra: &'static str| {
        let mut a = vec!["bench", "relight", "--preset", "tiny", "--frames", "1", "--warmup", "0"];
        a.extend(["--teacher-frames", "0", "--dram-frames", "0", "--hands", "1", "--json", extra, "--env"]);
        a
    };
    let out = rhands(&[args("--no-twin"), vec![&env]].concat());
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(v["twin"].is_null(), "{}", v["twin"]);
    // A Python named by RHANDS_TORCH_PYTHON that is not there is bad input: a clean error naming it.
    let out =
        common::rhands_env(&[args("--quiet"), vec![&env]].concat(), &[("RHANDS_TORCH_PYTHON", "/nonexistent/python")]);
    assert_clean_failure(&out, "/nonexistent/python");
    assert!(out.stdout.is_empty());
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
