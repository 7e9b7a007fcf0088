//! The primitives a hand template places at the cpu preset's UV grid (w = 32) with the two atlas
//! layouts: with the cell-aligned one every slot has a primitive, none needs the coverage repair
//! and the boxes' tangent sizes spread less; the uniform layout's tiles beat against the texel
//! grid (one, two or four texel centres per tile, boxes grown to close the gaps).

use rh_hand::{AtlasKind, HandModel, Side, SubjectParams};
use rh_volume::{GridConfig, PrimitiveGrid};

/// (valid primitives, boxes the coverage repair grew, p90 / p10 of the boxes' larger tangent
/// half-size) of subject `subject`'s right hand.
fn stats(subject: usize, atlas: AtlasKind) -> (usize, usize, f32) {
    let model = HandModel::procedural_with(&SubjectParams::preset(subject), Side::Right, atlas);
    let template = rh_infer::frame::hand_template(&model, 32, 4).unwrap();
    let placed = template.bind_grid();
    let plain_cfg = GridConfig { cover_surface: false, ..GridConfig::default() };
    let plain = PrimitiveGrid::build(&[model.bind_mesh()], 32, 4, &plain_cfg).unwrap();
    assert_eq!(placed.primitives.len(), plain.primitives.len());
    let grown = placed
        .primitives
        .iter()
        .zip(&plain.primitives)
        .filter(|(p, q)| (p.half_size / q.half_size).max_element() > 1.001)
        .count();
    let mut sizes: Vec<f32> = placed.primitives.iter().map(|p| p.half_size.x.max(p.half_size.y)).collect();
    sizes.sort_by(f32::total_cmp);
    let n = sizes.len();
    (n, grown, sizes[n * 9 / 10] / sizes[n / 10])
}

#[test]
fn the_aligned_atlas_places_an_even_set_of_primitives() {
    for subject in [0, 1] {
        let (valid, grown, spread) = stats(subject, AtlasKind::Aligned);
        let (u_valid, u_grown, u_spread) = stats(subject, AtlasKind::Uniform);
        assert_eq!((valid, grown), (32 * 32, 0), "subject {subject}: aligned");
        assert!(u_valid < valid && u_grown > 100, "subject {subject}: uniform {u_valid} valid, {u_grown} grown");
        assert!(spread < 2.2 && spread < 0.8 * u_spread, "subject {subject}: spread {spread} vs {u_spread}");
    }
}
