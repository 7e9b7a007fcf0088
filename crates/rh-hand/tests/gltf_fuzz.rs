//! Seeded, structure-aware mutations of the built-in GLB hands: the JSON chunk's accessors and
//! buffer views get other component types, element types, counts, offsets and strides, the
//! binary chunk is truncated or overwritten. Every mutant must load or fail with an error naming
//! the file, and nothing may panic, not even a panic that the loader catches (a panic hook counts
//! them). `RHANDS_FUZZ_CASES` sets the number of cases (default 300; the long run uses 10,000+) and
//! `RHANDS_FUZZ_SEED` which mutants (default 0, the suite's fixed set).

mod common;

use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

use common::{hands_dir, temp_dir};
use rh_core::rng::SplitMix64;
use rh_hand::{HandModel, Side};
use serde_json::Value;

static PANICS: AtomicUsize = AtomicUsize::new(0);

/// (JSON chunk, BIN chunk) of a GLB file.
fn split_glb(bytes: &[u8]) -> (Value, Vec<u8>) {
    let u32_at = |o: usize| u32::from_le_bytes(bytes[o..o + 4].try_into().unwrap()) as usize;
    let json_len = u32_at(12);
    let json: Value = serde_json::from_slice(&bytes[20..20 + json_len]).unwrap();
    let bin_at = 20 + json_len;
    let bin_len = u32_at(bin_at);
    (json, bytes[bin_at + 8..bin_at + 8 + bin_len].to_vec())
}

fn join_glb(json: &Value, bin: &[u8]) -> Vec<u8> {
    let mut j = serde_json::to_vec(json).unwrap();
    while !j.len().is_multiple_of(4) {
        j.push(b' ');
    }
    let mut b = bin.to_vec();
    while !b.len().is_multiple_of(4) {
        b.push(0);
    }
    let total = 12 + 8 + j.len() + 8 + b.len();
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(j.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&j);
    out.extend_from_slice(&(b.len() as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(&b);
    out
}

/// Values that break assumptions: zero, one, off by one, huge, negative, of the wrong kind.
fn odd_number(rng: &mut SplitMix64, around: i64) -> Value {
    match rng.below(8) {
        0 => Value::from(0),
        1 => Value::from(around.saturating_add(1)),
        2 => Value::from(around.saturating_sub(1)),
        3 => Value::from(around.saturating_mul(2).saturating_add(3)),
        4 => Value::from(u32::MAX),
        5 => Value::from(-1),
        6 => Value::from(i64::MAX),
        _ => Value::from(1),
    }
}

/// One mutation of the document or the binary chunk.
fn mutate(rng: &mut SplitMix64, json: &mut Value, bin: &mut Vec<u8>) {
    const TYPES: [&str; 7] = ["SCALAR", "VEC2", "VEC3", "VEC4", "MAT2", "MAT3", "MAT4"];
    const COMPONENTS: [i64; 7] = [5120, 5121, 5122, 5123, 5125, 5126, 1];
    let pick = |rng: &mut SplitMix64, v: &Value| v.as_array().map_or(0, |a| rng.below(a.len().max(1) as u64) as usize);
    match rng.below(9) {
        0 => {
            let i = pick(rng, &json["accessors"]);
            json["accessors"][i]["componentType"] = Value::from(COMPONENTS[rng.below(7) as usize]);
        }
        1 => {
            let i = pick(rng, &json["accessors"]);
            json["accessors"][i]["type"] = Value::from(TYPES[rng.below(7) as usize]);
        }
        2 => {
            let i = pick(rng, &json["accessors"]);
            let n = json["accessors"][i]["count"].as_i64().unwrap_or(1);
            json["accessors"][i]["count"] = odd_number(rng, n);
        }
        3 => {
            let i = pick(rng, &json["accessors"]);
            json["accessors"][i]["byteOffset"] = odd_number(rng, 4);
        }
        4 => {
            let i = pick(rng, &json["bufferViews"]);
            json["bufferViews"][i]["byteStride"] = odd_number(rng, 12);
        }
        5 => {
            let i = pick(rng, &json["bufferViews"]);
            let n = json["bufferViews"][i]["byteLength"].as_i64().unwrap_or(1);
            json["bufferViews"][i]["byteLength"] = odd_number(rng, n);
        }
        6 => {
            let i = pick(rng, &json["bufferViews"]);
            let n = json["bufferViews"][i]["byteOffset"].as_i64().unwrap_or(0);
            json["bufferViews"][i]["byteOffset"] = odd_number(rng, n);
        }
        7 => {
            let keep = rng.below(bin.len() as u64 + 1) as usize;
            bin.truncate(keep);
        }
        _ => {
            // Overwrite a few bytes (indices, joints, weights or matrices become garbage).
            for _ in 0..1 + rng.below(16) {
                if !bin.is_empty() {
                    let at = rng.below(bin.len() as u64) as usize;
                    bin[at] = rng.below(256) as u8;
                }
            }
        }
    }
}

#[test]
fn mutated_glb_hands_load_or_fail_cleanly_without_panicking() {
    let cases: u64 = std::env::var("RHANDS_FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(300);
    let seed: u64 = std::env::var("RHANDS_FUZZ_SEED").ok().and_then(|v| v.parse().ok()).unwrap_or(0);
    let previous = std::panic::take_hook();
    std::panic::set_hook(Box::new(|info| {
        PANICS.fetch_add(1, Ordering::SeqCst);
        eprintln!("panic: {info}");
    }));
    let dir = temp_dir("gltf-fuzz");
    let mut failures = Vec::new();
    let (mut loaded, mut refused) = (0, 0);
    for (file, side) in [("right.glb", Side::Right), ("left.glb", Side::Left)] {
        let original = std::fs::read(hands_dir().join(file)).unwrap();
        let (json, bin) = split_glb(&original);
        for case in 0..cases / 2 {
            let mut rng = SplitMix64::stream(case, 0x61F ^ seed.wrapping_mul(0x9E37_79B9));
            let (mut j, mut b) = (json.clone(), bin.clone());
            for _ in 0..1 + rng.below(3) {
                mutate(&mut rng, &mut j, &mut b);
            }
            let path = dir.join(format!("case{case}_{file}"));
            std::fs::write(&path, join_glb(&j, &b)).unwrap();
            let before = PANICS.load(Ordering::SeqCst);
            let start = std::time::Instant::now();
            let result = std::panic::catch_unwind(|| HandModel::from_gltf(Path::new(&path), side));
            let panicked = PANICS.load(Ordering::SeqCst) > before;
            if start.elapsed().as_secs_f64() > 5.0 {
                failures.push(format!("{file} case {case}: took {:.0} s", start.elapsed().as_secs_f64()));
            }
            match result {
                Ok(Ok(_)) if !panicked => loaded += 1,
                Ok(Err(e)) if !panicked && e.to_string().contains(&format!("case{case}_{file}")) => refused += 1,
                Ok(Err(e)) if !panicked => failures.push(format!("{file} case {case}: error without the file: {e}")),
                _ => failures.push(format!("{file} case {case}: panicked")),
            }
            std::fs::remove_file(&path).ok();
        }
    }
    std::panic::set_hook(previous);
    eprintln!("glTF mutations: {cases} cases, {loaded} loaded, {refused} refused with an error naming the file");
    std::fs::remove_dir_all(&dir).ok();
    assert!(failures.is_empty(), "{} of {cases} cases failed:\n{}", failures.len(), failures.join("\n"));
    assert!(refused > 0, "the mutations must hit something ({loaded} loaded)");
}

/// Known-bad files the harness found, each a class that was fixed at its loader.
#[test]
fn known_bad_glb_files_are_refused_quickly() {
    let bad = rh_core::assets::require("fixtures/bad").unwrap();
    // Texture coordinates overwritten with garbage: every triangle spanned the atlas and painting
    // the skin maps took hours.
    let start = std::time::Instant::now();
    let e = HandModel::from_gltf(&bad.join("gltf_uv_span_left.glb"), Side::Left).unwrap_err().to_string();
    assert!(e.contains("gltf_uv_span_left.glb") && e.contains("TEXCOORD_0"), "{e}");
    assert!(start.elapsed().as_secs_f64() < 5.0);
}
