//! Unit tests of the change benchmark: the evaluation matrix's cells, the heat map's
//! squares, and the ROC of known scores.

use super::matrix::{GLYPH, SQUARE, write_heat_png};
use super::*;

#[test]
fn the_matrix_has_today_each_factor_alone_and_the_field_with_all() {
    let names: std::collections::BTreeSet<&str> = CELLS.iter().map(|c| c.0).collect();
    assert_eq!(names.len(), CELLS.len(), "cell names are unique");
    assert_eq!(CELLS[0], ("today", Conditions::TODAY));
    let t = Conditions::TODAY;
    let differs = |c: &Conditions| {
        [
            c.route != t.route,
            c.depth != t.depth,
            c.mask_edge_px != t.mask_edge_px,
            c.pose_noise != t.pose_noise,
            c.light != t.light,
            c.relocalised != t.relocalised,
        ]
    };
    for (name, c) in &CELLS[1..CELLS.len() - 1] {
        assert_eq!(differs(c).iter().filter(|d| **d).count(), 1, "{name} changes one factor");
    }
    let (name, field) = CELLS[CELLS.len() - 1];
    assert_eq!(name, "field");
    assert!(differs(&field).iter().all(|d| *d), "the field cell changes every factor");
}

#[test]
fn the_heat_map_has_a_named_square_per_cell_and_environment() {
    let dir = std::env::temp_dir().join(format!("vigil-heat-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("h.png");
    let heat = [vec![Some(1.0), Some(0.0), None], vec![Some(0.5), None, Some(0.9)]];
    write_heat_png(&p, &["today", "field"], &["home", "office", "all"], &heat).unwrap();
    let mut reader =
        png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&p).unwrap())).read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    let [sw, sh] = SQUARE;
    let left = GLYPH * 6;
    let top = 2 * GLYPH;
    assert_eq!((info.width as usize, info.height as usize), (left + 3 * sw, top + 2 * sh));
    let w = info.width as usize;
    let px = |x: usize, y: usize| [buf[(y * w + x) * 3], buf[(y * w + x) * 3 + 1], buf[(y * w + x) * 3 + 2]];
    // Near each square's left edge, away from its text.
    let at = |r: usize, c: usize| px(left + c * sw + 4, top + r * sh + sh / 2);
    assert_eq!(at(0, 0), [0, 200, 40], "HM 1 is green");
    assert_eq!(at(0, 1), [220, 0, 40], "HM 0 is red");
    assert_eq!(at(0, 2), [160, 160, 160], "no figure is grey");
    // Text: black pixels in the row names' margin, the column names' band and a square.
    let black = |x0: usize, y0: usize, x1: usize, y1: usize| {
        (y0..y1).flat_map(|y| (x0..x1).map(move |x| (x, y))).filter(|&(x, y)| px(x, y) == [0, 0, 0]).count()
    };
    assert!(black(0, top, left, top + sh) > 20, "the first row is named");
    assert!(black(left, 0, left + sw, top) > 20, "the first column is named");
    assert!(black(left + 1, top + 1, left + sw - 1, top + sh - 1) > 20, "the value is written");
    assert_eq!(black(0, 0, left, top), 0, "the corner is blank");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn roc_of_a_perfect_and_a_useless_score() {
    let perfect = [(0.9, true), (0.8, true), (0.2, false), (0.1, false)];
    let (pts, auc) = roc(&perfect);
    assert!((auc - 1.0).abs() < 1e-12);
    assert_eq!(operating_points(&pts), (1.0, 1.0, 1.0));
    let tied = [(0.5, true), (0.5, false)];
    let (pts, auc) = roc(&tied);
    assert!((auc - 0.5).abs() < 1e-12);
    assert_eq!(operating_points(&pts).2, 0.0);
}
