//! Capture round trip: a tiny capture is written, reopened with validation, resumed after a file
//! is deleted, and corrupt metadata is reported by name.

use std::sync::atomic::{AtomicU64, Ordering};

use rh_stage::capture::image_count;
use rh_stage::{Capture, CaptureConfig, capture};

#[test]
fn tiny_capture_round_trips_and_resumes() {
    let dir = std::env::temp_dir().join(format!("rh-stage-capture-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    let mut cfg = CaptureConfig::preset("tiny").unwrap();
    cfg.poses = 2;
    cfg.lights = 4;
    let done = AtomicU64::new(0);
    let s = capture(&dir, &cfg, &|n| {
        done.fetch_add(n, Ordering::Relaxed);
    })
    .unwrap();
    assert_eq!(done.load(Ordering::Relaxed), image_count(&cfg));
    assert_eq!(s.images_written as u64, image_count(&cfg));
    let cap = Capture::open(&dir).unwrap();
    assert_eq!(cap.cameras.len(), 2);
    assert_eq!(cap.rig.len(), 4);
    assert_eq!(cap.frames.sequences[0].frames.len(), 2);
    assert_eq!(cap.splits.test_frames["right"], vec![1]);
    assert_eq!(cap.splits.train_lights.len() + cap.splits.test_lights.len(), 4);
    // The hand is in view of every camera, and the full image is the sum of the OLATs.
    for cam in 0..2 {
        let mask = cap.read_mask(0, 0, cam).unwrap();
        let covered = mask.data.iter().filter(|m| **m > 0.5).count();
        assert!(covered > 30, "camera {cam}: {covered} pixels");
        let mut sum = cap.read_olat(0, 0, cam, 0).unwrap();
        for l in 1..4 {
            sum = sum.add(&cap.read_olat(0, 0, cam, l).unwrap()).unwrap();
        }
        let full = cap.read_full(0, 0, cam).unwrap();
        let peak = full.data.iter().map(|p| p.max_element()).fold(0.0, f32::max);
        assert!(peak > 0.0 && full.max_abs_diff(&sum) <= 1e-5 * peak);
    }
    // Delete one OLAT and truncate another: reopening names the missing file; a rerun redoes
    // exactly those (and the full images that depend on them) and reproduces the bytes.
    let victim = cap.layout.olat("right", "frame001", "cam01", "light002");
    let before = std::fs::read(&victim).unwrap();
    std::fs::remove_file(&victim).unwrap();
    let e = Capture::open(&dir).unwrap_err().to_string();
    assert!(e.contains("light002.exr") && e.contains("missing"), "{e}");
    let truncated = cap.layout.olat("right", "frame000", "cam00", "light001");
    let bytes = std::fs::read(&truncated).unwrap();
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).unwrap();
    let s = capture(&dir, &cfg, &|_| {}).unwrap();
    assert_eq!(s.images_written, 4, "two OLATs and their two full images");
    assert_eq!(std::fs::read(&victim).unwrap(), before);
    assert_eq!(std::fs::read(&truncated).unwrap(), bytes);
    Capture::open(&dir).unwrap();
    // A different configuration into the same folder is refused.
    let mut other = cfg.clone();
    other.seed = 9;
    assert!(capture(&dir, &other, &|_| {}).unwrap_err().to_string().contains("capture.json"));
    // Malformed metadata is named.
    std::fs::write(cap.layout.calibration(), "{\"cameras\": [{\"name\": \"cam00\"}]}").unwrap();
    let e = Capture::open(&dir).unwrap_err().to_string();
    assert!(e.contains("calibration.json") && e.contains("missing field"), "{e}");
    std::fs::remove_file(cap.layout.splits()).unwrap();
    std::fs::write(cap.layout.calibration(), "{}").unwrap();
    assert!(Capture::open(&dir).unwrap_err().to_string().contains("calibration.json"));
    std::fs::remove_dir_all(dir).ok();
}
