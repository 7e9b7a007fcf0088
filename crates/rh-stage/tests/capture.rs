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
    assert_eq!(cap.camera_count(), 2);
    assert_eq!(cap.rig.len(), 4);
    assert_eq!(cap.frames.sequences[0].frames.len(), 2);
    assert_eq!(cap.splits.test_frames["right"], vec![1]);
    assert_eq!(cap.splits.train_lights.len() + cap.splits.test_lights.len(), 4);
    // The measured noise: the held-out images (8 spp) are nearer the 32-spp reference than
    // the 2-spp training images.
    let noise = cap.noise.as_ref().expect("noise.json");
    assert_eq!((noise.training_spp, noise.eval_spp, noise.reference_spp), (2, 8, 32));
    let n = &noise.sequences["right"];
    assert!(n.images == 2 && n.eval_mse_e3 < n.training_mse_e3 && n.eval_ssim > n.training_ssim, "{n:?}");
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
    // Layout version 1 (every frame seen by the nominal ring) still opens, with the ring's
    // cameras; a version-2 calibration without its framed cameras is refused by name.
    let info_text = std::fs::read_to_string(cap.layout.info()).unwrap();
    let cal_text = std::fs::read_to_string(cap.layout.calibration()).unwrap();
    let mut cal: rh_stage::dataset::Calibration = serde_json::from_str(&cal_text).unwrap();
    assert_ne!(cap.camera(0, 0, 1), cap.camera(0, 1, 1), "each frame has its own framing");
    cal.framed.clear();
    rh_stage::dataset::write_json(&cap.layout.calibration(), &cal).unwrap();
    let e = Capture::open(&dir).unwrap_err().to_string();
    assert!(e.contains("calibration.json") && e.contains("framed"), "{e}");
    let mut v1_info = cap.info.clone();
    (v1_info.version, v1_info.eval_samples_per_pixel) = (1, None);
    rh_stage::dataset::write_json(&cap.layout.info(), &v1_info).unwrap();
    let v1 = Capture::open(&dir).unwrap();
    let ring = rh_stage::capture::nominal_rig(2, cfg.camera_distance, cfg.width, cfg.height).unwrap();
    assert_eq!((*v1.camera(0, 1, 1), *v1.camera(0, 0, 0)), (ring[1], ring[0]));
    std::fs::write(cap.layout.info(), &info_text).unwrap();
    std::fs::write(cap.layout.calibration(), &cal_text).unwrap();
    Capture::open(&dir).unwrap();
    // The atlas: a new capture records the cell-aligned layout and its hand has it; a capture
    // written before the field has the uniform layout; an unknown layout is refused by name.
    use rh_hand::{AtlasKind, Side};
    assert_eq!(cap.info.atlas.as_deref(), Some("aligned"));
    assert!(cap.info.hand_model(Side::Right).unwrap().atlas().unwrap().is_aligned());
    let mut old_info = cap.info.clone();
    old_info.atlas = None;
    rh_stage::dataset::write_json(&cap.layout.info(), &old_info).unwrap();
    let old = Capture::open(&dir).unwrap();
    assert_eq!(old.info.atlas_kind().unwrap(), AtlasKind::Uniform);
    assert!(!old.info.hand_model(Side::Right).unwrap().atlas().unwrap().is_aligned());
    assert!(!std::fs::read_to_string(cap.layout.info()).unwrap().contains("atlas"));
    old_info.atlas = Some("ptex".into());
    rh_stage::dataset::write_json(&cap.layout.info(), &old_info).unwrap();
    let e = Capture::open(&dir).unwrap_err().to_string();
    assert!(e.contains("capture.json") && e.contains("atlas") && e.contains("ptex"), "{e}");
    std::fs::write(cap.layout.info(), &info_text).unwrap();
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

/// The framed cameras of the cpu preset's sequences: one hand's mask covers at least a quarter of
/// the image on average (two hands: their union), and every camera sees the hands whole (no
/// covered pixel on the image border).
#[test]
fn framed_cameras_fill_a_quarter_of_the_image() {
    use std::collections::HashMap;
    use std::sync::Arc;

    use rh_hand::{HandModel, SequenceKind, Side};
    use rh_stage::capture::{capture_frames, frame_geometry, framed_cameras};
    use rh_stage::render::GBuffer;

    let cfg = CaptureConfig::preset("cpu").unwrap();
    let models: HashMap<Side, Arc<HandModel>> = [Side::Right, Side::Left]
        .into_iter()
        .map(|s| (s, Arc::new(HandModel::load(&cfg.subject, s).unwrap())))
        .collect();
    for kind in [SequenceKind::Right, SequenceKind::Left, SequenceKind::Both] {
        let (mut sum, mut n, mut least) = (0.0, 0, 1.0f64);
        for frame in capture_frames(kind, cfg.poses, cfg.seed) {
            let geom = frame_geometry(&models, &frame).unwrap();
            let cams = framed_cameras(cfg.cameras, cfg.camera_distance, cfg.framing_margin, &geom, 128, 128).unwrap();
            for cam in &cams {
                let mask = GBuffer::trace(&geom, cam, 1, 0).mask();
                let covered = mask.data.iter().filter(|m| **m > 0.5).count() as f64 / mask.data.len() as f64;
                let (w, h) = (mask.width as usize, mask.height as usize);
                let border = (0..w).any(|x| mask.data[x] > 0.0 || mask.data[(h - 1) * w + x] > 0.0)
                    || (0..h).any(|y| mask.data[y * w] > 0.0 || mask.data[y * w + w - 1] > 0.0);
                assert!(!border, "{kind:?}: the hands touch the image border");
                sum += covered;
                least = least.min(covered);
                n += 1;
            }
        }
        let mean = sum / n as f64;
        eprintln!("{kind:?}: mean mask coverage {:.1} % (least {:.1} %) over {n} images", 100.0 * mean, 100.0 * least);
        assert!(mean >= 0.25, "{kind:?}: mean coverage {mean}");
    }
}
