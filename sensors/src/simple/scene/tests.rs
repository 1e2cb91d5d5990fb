//! Unit tests of the simple scene: faces cover their planes and the lamp lights what is
//! under it.

use super::*;

#[test]
fn faces_cover_their_planes() {
    let scene = Scene::new(1);
    assert_eq!(scene.faces.len(), 6 + 6 * FURNITURE.len());
    // The floor spans the room at 64 texels per metre.
    assert_eq!((scene.faces[4].width, scene.faces[4].height), (384, 320));
    // Every furniture face has texels and starts at the box's corner (to the texel).
    for (b, f) in FURNITURE.iter().enumerate() {
        let face = &scene.faces[furniture_face(b, 2, 1)];
        assert!(face.width > 0 && face.height > 0);
        assert!((face.origin_m[0] - f.min_m[0]).abs() <= 1.0 / TEXELS_PER_M);
    }
}

#[test]
fn lighting_is_brighter_under_the_lamp() {
    let under = light([3.0, 2.5, 0.0], 2, 1.0);
    let corner = light([0.1, 0.1, 0.0], 2, 1.0);
    assert!(under > corner && corner > AMBIENT);
    // A face turned away from the light only gets ambient.
    assert_eq!(light([3.0, 2.5, 0.0], 2, -1.0), AMBIENT);
}
