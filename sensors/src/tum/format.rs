//! The text side of a TUM RGB-D sequence: the `rgb.txt` / `depth.txt` image lists, the
//! `groundtruth.txt` trajectory, the optional `camera.txt`, timestamp association and pose
//! interpolation. Pure functions of the text, so every rule is tested without a single image.
//!
//! Timestamps are parsed from their decimal text straight to integer nanoseconds, never
//! through `f64` (a Unix time with six decimals has 16 significant digits, more than `f64`
//! holds exactly): association and interpolation then compare exact integers, and a pose
//! written at a frame's timestamp is found again bit for bit.

use std::path::Path;

use crate::source::{Intrinsics, WorldFromCamera};

use super::TumError;

/// One line of `rgb.txt` or `depth.txt`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ListEntry {
    /// The image's timestamp, nanoseconds.
    pub stamp_ns: u64,
    /// The image path as written, relative to the sequence directory.
    pub path: String,
    /// 1-based line number in the list file, for error messages.
    pub line: usize,
}

/// One line of `groundtruth.txt`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseSample {
    /// Timestamp, nanoseconds.
    pub stamp_ns: u64,
    /// `world_from_camera` with a normalised quaternion.
    pub world_from_camera: WorldFromCamera,
}

/// Why a timestamp did not parse.
enum StampError {
    /// Not a number at all.
    Malformed,
    /// NaN or infinite.
    NonFinite,
    /// Negative, or beyond `u64` nanoseconds (year 2554).
    OutOfRange,
}

/// Parses a timestamp in seconds (`1305031102.175304`) to nanoseconds, exactly for plain
/// decimals (rounded half up beyond nine decimals); other float spellings (`1.3e9`) go
/// through `f64`.
fn parse_stamp(s: &str) -> Result<u64, StampError> {
    let body = s.strip_prefix('+').unwrap_or(s);
    let (int, frac) = body.split_once('.').unwrap_or((body, ""));
    let plain = !(int.is_empty() && frac.is_empty())
        && int.bytes().all(|b| b.is_ascii_digit())
        && frac.bytes().all(|b| b.is_ascii_digit());
    if plain {
        let mut secs: u64 = 0;
        for b in int.bytes() {
            secs = secs
                .checked_mul(10)
                .and_then(|v| v.checked_add(u64::from(b - b'0')))
                .ok_or(StampError::OutOfRange)?;
        }
        let digits = frac.as_bytes();
        let mut ns: u64 = 0;
        for i in 0..9 {
            ns = ns * 10 + digits.get(i).map_or(0, |b| u64::from(b - b'0'));
        }
        if digits.get(9).is_some_and(|&b| b >= b'5') {
            ns += 1;
        }
        return secs.checked_mul(1_000_000_000).and_then(|v| v.checked_add(ns)).ok_or(StampError::OutOfRange);
    }
    let v: f64 = s.parse().map_err(|_| StampError::Malformed)?;
    if !v.is_finite() {
        return Err(StampError::NonFinite);
    }
    let ns = (v * 1e9).round();
    // `u64::MAX as f64` rounds up to 2^64, so `<` keeps the cast in range.
    if !(0.0..(u64::MAX as f64)).contains(&ns) {
        return Err(StampError::OutOfRange);
    }
    Ok(ns as u64)
}

/// Writes a timestamp the way TUM's tools do: seconds with six decimals (rounded to the
/// microsecond).
pub fn format_stamp(stamp_ns: u64) -> String {
    let us = stamp_ns / 1000 + u64::from(stamp_ns % 1000 >= 500);
    format!("{}.{:06}", us / 1_000_000, us % 1_000_000)
}

/// The data lines of a TUM text file: `(1-based line number, fields)`. Like TUM's
/// `associate.py`, commas and tabs separate fields as spaces do, and lines starting with `#`
/// are comments.
fn data_lines(text: &str) -> impl Iterator<Item = (usize, Vec<&str>)> {
    text.lines().enumerate().filter_map(|(i, line)| {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            return None;
        }
        let fields = line.split(|c: char| c == ',' || c.is_whitespace()).filter(|f| !f.is_empty()).collect();
        Some((i + 1, fields))
    })
}

fn stamp_field(file: &Path, line: usize, field: &str) -> Result<u64, TumError> {
    parse_stamp(field).map_err(|e| match e {
        StampError::NonFinite => TumError::NonFinite { file: file.to_owned(), line, field: "timestamp" },
        StampError::Malformed => TumError::Line {
            file: file.to_owned(),
            line,
            detail: format!("timestamp {field:?} is not a number"),
        },
        StampError::OutOfRange => TumError::Line {
            file: file.to_owned(),
            line,
            detail: format!("timestamp {field:?} is negative or too large"),
        },
    })
}

fn number_field(file: &Path, line: usize, name: &'static str, field: &str) -> Result<f64, TumError> {
    let v: f64 = field.parse().map_err(|_| TumError::Line {
        file: file.to_owned(),
        line,
        detail: format!("{name} {field:?} is not a number"),
    })?;
    if v.is_finite() { Ok(v) } else { Err(TumError::NonFinite { file: file.to_owned(), line, field: name }) }
}

/// Sorts by timestamp and rejects a timestamp that appears twice (which image or pose would
/// it mean?).
fn sort_unique<T>(file: &Path, items: &mut [T], key: impl Fn(&T) -> (u64, usize)) -> Result<(), TumError> {
    items.sort_by_key(|t| key(t));
    for pair in items.windows(2) {
        let ((a, _), (b, line)) = (key(&pair[0]), key(&pair[1]));
        if a == b {
            return Err(TumError::DuplicateStamp { file: file.to_owned(), line, stamp_s: format_stamp(a) });
        }
    }
    Ok(())
}

/// Parses an image list (`timestamp filename` per line), sorted by timestamp. `file` names
/// the list in errors. Fields after the filename are joined to it with single spaces, so a
/// path with a space survives.
pub fn parse_list(text: &str, file: &Path) -> Result<Vec<ListEntry>, TumError> {
    let mut entries = Vec::new();
    for (line, fields) in data_lines(text) {
        if fields.len() < 2 {
            return Err(TumError::Line {
                file: file.to_owned(),
                line,
                detail: "expected `timestamp filename`".into(),
            });
        }
        let stamp_ns = stamp_field(file, line, fields[0])?;
        entries.push(ListEntry { stamp_ns, path: fields[1..].join(" "), line });
    }
    sort_unique(file, &mut entries, |e| (e.stamp_ns, e.line))?;
    Ok(entries)
}

/// Parses `groundtruth.txt` (`timestamp tx ty tz qx qy qz qw` per line), sorted by timestamp,
/// quaternions normalised.
pub fn parse_groundtruth(text: &str, file: &Path) -> Result<Vec<PoseSample>, TumError> {
    const NAMES: [&str; 7] = ["tx", "ty", "tz", "qx", "qy", "qz", "qw"];
    let mut samples = Vec::new();
    let mut lines = Vec::new();
    for (line, fields) in data_lines(text) {
        if fields.len() != 8 {
            return Err(TumError::Line {
                file: file.to_owned(),
                line,
                detail: format!("expected 8 fields `timestamp tx ty tz qx qy qz qw`, found {}", fields.len()),
            });
        }
        let stamp_ns = stamp_field(file, line, fields[0])?;
        let mut v = [0.0; 7];
        for (k, (slot, name)) in v.iter_mut().zip(NAMES).enumerate() {
            *slot = number_field(file, line, name, fields[k + 1])?;
        }
        let q = [v[3], v[4], v[5], v[6]];
        let n = q.iter().map(|c| c * c).sum::<f64>().sqrt();
        if !(n.is_finite() && n > 1e-9) {
            return Err(TumError::Line {
                file: file.to_owned(),
                line,
                detail: "the quaternion has zero length".into(),
            });
        }
        let world_from_camera = WorldFromCamera::from_parts([v[0], v[1], v[2]], q.map(|c| c / n));
        samples.push(PoseSample { stamp_ns, world_from_camera });
        lines.push(line);
    }
    let mut keyed: Vec<(PoseSample, usize)> = samples.into_iter().zip(lines).collect();
    sort_unique(file, &mut keyed, |(s, line)| (s.stamp_ns, *line))?;
    Ok(keyed.into_iter().map(|(s, _)| s).collect())
}

/// Parses `camera.txt`: one data line `fx fy cx cy` (pixels), `#` comments allowed.
pub fn parse_camera(text: &str, file: &Path) -> Result<Intrinsics, TumError> {
    const NAMES: [&str; 4] = ["fx", "fy", "cx", "cy"];
    let mut found = None;
    for (line, fields) in data_lines(text) {
        if found.is_some() {
            return Err(TumError::Line {
                file: file.to_owned(),
                line,
                detail: "expected a single line `fx fy cx cy`".into(),
            });
        }
        if fields.len() != 4 {
            return Err(TumError::Line {
                file: file.to_owned(),
                line,
                detail: format!("expected 4 fields `fx fy cx cy`, found {}", fields.len()),
            });
        }
        let mut v = [0.0; 4];
        for (k, (slot, name)) in v.iter_mut().zip(NAMES).enumerate() {
            *slot = number_field(file, line, name, fields[k])?;
        }
        if v[0] <= 0.0 || v[1] <= 0.0 {
            return Err(TumError::Line {
                file: file.to_owned(),
                line,
                detail: "focal lengths must be positive".into(),
            });
        }
        found = Some(Intrinsics { fx_px: v[0], fy_px: v[1], cx_px: v[2], cy_px: v[3] });
    }
    found.ok_or_else(|| TumError::Line {
        file: file.to_owned(),
        line: 0,
        detail: "no `fx fy cx cy` line".into(),
    })
}

/// Pairs two sorted timestamp lists like TUM's `associate.py`: among all pairs closer than
/// `max_dt_ns` (strictly), the closest pairs are taken first, each timestamp at most once
/// (ties go to the earlier first, then earlier second timestamp). Returns index pairs
/// `(i_first, i_second)` in time order of the first list.
pub fn associate(first_ns: &[u64], second_ns: &[u64], max_dt_ns: u64) -> Vec<(usize, usize)> {
    let mut candidates = Vec::new();
    let mut lo = 0;
    for (i, &a) in first_ns.iter().enumerate() {
        while lo < second_ns.len() && second_ns[lo] < a && a - second_ns[lo] >= max_dt_ns {
            lo += 1;
        }
        for (j, &b) in second_ns.iter().enumerate().skip(lo) {
            let diff = a.abs_diff(b);
            if b > a && diff >= max_dt_ns {
                break;
            }
            if diff < max_dt_ns {
                candidates.push((diff, i, j));
            }
        }
    }
    // Sorted inputs: index order is timestamp order, so this is associate.py's (diff, a, b) sort.
    candidates.sort_unstable();
    let (mut used_a, mut used_b) = (vec![false; first_ns.len()], vec![false; second_ns.len()]);
    let mut matches = Vec::new();
    for (_, i, j) in candidates {
        if !used_a[i] && !used_b[j] {
            used_a[i] = true;
            used_b[j] = true;
            matches.push((i, j));
        }
    }
    matches.sort_unstable();
    matches
}

/// Spherical linear interpolation between unit quaternions, `t` in `[0, 1]`, along the
/// shorter arc; the result is normalised.
pub fn slerp(q0: [f64; 4], q1: [f64; 4], t: f64) -> [f64; 4] {
    let mut dot: f64 = q0.iter().zip(q1).map(|(a, b)| a * b).sum();
    let q1 = if dot < 0.0 {
        dot = -dot;
        q1.map(|c| -c)
    } else {
        q1
    };
    let (w0, w1) = if dot > 0.9995 {
        // Nearly parallel: sin(theta) is ~0, and linear interpolation is exact enough.
        (1.0 - t, t)
    } else {
        let theta = dot.clamp(-1.0, 1.0).acos();
        let s = theta.sin();
        (((1.0 - t) * theta).sin() / s, (t * theta).sin() / s)
    };
    let q = [0, 1, 2, 3].map(|k| w0 * q0[k] + w1 * q1[k]);
    let n = q.iter().map(|c| c * c).sum::<f64>().sqrt();
    q.map(|c| c / n)
}

/// The pose at `stamp_ns`: a sample with exactly that timestamp as is, otherwise linear
/// translation and slerped rotation between the two samples around it, if they are at most
/// `max_gap_ns` apart. `None` outside the trajectory or across a gap. `samples` must be
/// sorted by timestamp (as [`parse_groundtruth`] returns them).
pub fn interpolate(samples: &[PoseSample], stamp_ns: u64, max_gap_ns: u64) -> Option<WorldFromCamera> {
    let k = samples.partition_point(|s| s.stamp_ns < stamp_ns);
    if let Some(s) = samples.get(k).filter(|s| s.stamp_ns == stamp_ns) {
        return Some(s.world_from_camera);
    }
    let (a, b) = (samples.get(k.checked_sub(1)?)?, samples.get(k)?);
    let gap = b.stamp_ns - a.stamp_ns;
    if gap > max_gap_ns {
        return None;
    }
    let t = (stamp_ns - a.stamp_ns) as f64 / gap as f64;
    let (pa, pb) = (a.world_from_camera, b.world_from_camera);
    let translation_m =
        [0, 1, 2].map(|i| pa.translation_m()[i] + t * (pb.translation_m()[i] - pa.translation_m()[i]));
    Some(WorldFromCamera::from_parts(translation_m, slerp(pa.quat_xyzw(), pb.quat_xyzw(), t)))
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000_000;

    fn file() -> &'static Path {
        Path::new("x.txt")
    }

    #[test]
    fn stamps_parse_exactly() {
        let p = |s: &str| parse_stamp(s).ok();
        assert_eq!(p("1305031102.175304"), Some(1_305_031_102 * S + 175_304_000));
        assert_eq!(p("1305031102"), Some(1_305_031_102 * S));
        assert_eq!(p("0.5"), Some(S / 2));
        assert_eq!(p(".5"), Some(S / 2));
        assert_eq!(p("7."), Some(7 * S));
        assert_eq!(p("+1.0000000015"), Some(S + 2));
        assert_eq!(p("1.0000000014"), Some(S + 1));
        assert_eq!(p("1.3e9"), Some(1_300_000_000 * S));
        assert!(matches!(parse_stamp("nan"), Err(StampError::NonFinite)));
        assert!(matches!(parse_stamp("inf"), Err(StampError::NonFinite)));
        assert!(matches!(parse_stamp("-1"), Err(StampError::OutOfRange)));
        assert!(matches!(parse_stamp("99999999999999999999"), Err(StampError::OutOfRange)));
        for bad in ["", ".", "1.2.3", "abc", "1,5", "0x10"] {
            assert!(matches!(parse_stamp(bad), Err(StampError::Malformed)), "{bad:?}");
        }
    }

    #[test]
    fn stamps_format_with_six_decimals() {
        assert_eq!(format_stamp(1_305_031_102 * S + 175_304_000), "1305031102.175304");
        assert_eq!(format_stamp(S + 999_999_500), "2.000000");
        assert_eq!(format_stamp(S + 499), "1.000000");
        assert_eq!(format_stamp(0), "0.000000");
        let ns = 1_700_000_000 * S + 123_456_000;
        assert_eq!(parse_stamp(&format_stamp(ns)).ok(), Some(ns));
    }

    #[test]
    fn lists_parse_like_associate_py() {
        let text =
            "# color images\n# timestamp filename\n\n2.0 rgb/2.png\n1.0,rgb/1.png\n3.0\trgb/my file.png\n";
        let l = parse_list(text, file()).unwrap();
        let got: Vec<_> = l.iter().map(|e| (e.stamp_ns, e.path.as_str(), e.line)).collect();
        assert_eq!(got, [(S, "rgb/1.png", 5), (2 * S, "rgb/2.png", 4), (3 * S, "rgb/my file.png", 6)]);
    }

    #[test]
    fn bad_list_lines_name_file_and_line() {
        let e = parse_list("# h\n1.0 a.png\n2.0\n", file()).unwrap_err();
        assert!(matches!(&e, TumError::Line { line: 3, .. }), "{e}");
        assert!(e.to_string().starts_with("x.txt:3:"), "{e}");
        let e = parse_list("zz a.png\n", file()).unwrap_err();
        assert!(matches!(e, TumError::Line { line: 1, .. }), "{e}");
        let e = parse_list("1.0 a.png\nNaN b.png\n", file()).unwrap_err();
        assert!(matches!(e, TumError::NonFinite { line: 2, field: "timestamp", .. }), "{e}");
        let e = parse_list("1.0 a.png\n1.000000 b.png\n", file()).unwrap_err();
        assert!(matches!(e, TumError::DuplicateStamp { line: 2, .. }), "{e}");
    }

    #[test]
    fn groundtruth_parses_and_rejects_bad_numbers() {
        let text = "# ground truth trajectory\n# timestamp tx ty tz qx qy qz qw\n1.0 1 2 3 0 0 0 2\n0.5 0 0 0 0 0 0 1\n";
        let g = parse_groundtruth(text, file()).unwrap();
        assert_eq!(g.len(), 2);
        assert_eq!(g[0].stamp_ns, S / 2);
        assert_eq!(
            g[1].world_from_camera,
            WorldFromCamera::from_parts([1.0, 2.0, 3.0], [0.0, 0.0, 0.0, 1.0])
        );
        let e = parse_groundtruth("1.0 1 2 3 0 0 0\n", file()).unwrap_err();
        assert!(matches!(e, TumError::Line { line: 1, .. }), "{e}");
        let e = parse_groundtruth("1.0 1 2 3 0 0 0 1\n2.0 1 NaN 3 0 0 0 1\n", file()).unwrap_err();
        assert!(matches!(e, TumError::NonFinite { line: 2, field: "ty", .. }), "{e}");
        let e = parse_groundtruth("1.0 1 2 3 0 0 0 inf\n", file()).unwrap_err();
        assert!(matches!(e, TumError::NonFinite { field: "qw", .. }), "{e}");
        let e = parse_groundtruth("1.0 1 2 3 0 0 0 0\n", file()).unwrap_err();
        assert!(matches!(e, TumError::Line { .. }), "{e}");
        let e = parse_groundtruth("1.0 1 2 x 0 0 0 1\n", file()).unwrap_err();
        assert!(e.to_string().contains("tz \"x\" is not a number"), "{e}");
    }

    #[test]
    fn camera_file() {
        let k = parse_camera("# fx fy cx cy\n517.3 516.5 318.6 255.3\n", file()).unwrap();
        assert_eq!(k, Intrinsics { fx_px: 517.3, fy_px: 516.5, cx_px: 318.6, cy_px: 255.3 });
        assert!(matches!(parse_camera("1 2 3\n", file()), Err(TumError::Line { line: 1, .. })));
        assert!(matches!(parse_camera("1 2 3 4\n1 2 3 4\n", file()), Err(TumError::Line { line: 2, .. })));
        assert!(matches!(parse_camera("# nothing\n", file()), Err(TumError::Line { .. })));
        assert!(matches!(parse_camera("0 1 2 3\n", file()), Err(TumError::Line { .. })));
        assert!(matches!(parse_camera("1 nan 2 3\n", file()), Err(TumError::NonFinite { field: "fy", .. })));
    }

    #[test]
    fn association_is_greedy_closest_first_and_one_to_one() {
        let ms = |v: &[u64]| v.iter().map(|m| m * 1_000_000).collect::<Vec<_>>();
        // Depth jittered around the rgb stamps. rgb 100 has no depth within 20 ms; rgb 133 and
        // 166 both want depth 150, which goes to 166 (16 ms) only after 133 took 140 (7 ms);
        // rgb 200 takes 195 (5 ms) and depth 212 is left over.
        let rgb = ms(&[0, 33, 66, 100, 133, 166, 200]);
        let depth = ms(&[3, 30, 70, 140, 150, 195, 212]);
        let m = associate(&rgb, &depth, 20_000_000);
        assert_eq!(m, [(0, 0), (1, 1), (2, 2), (4, 3), (5, 4), (6, 5)]);
        // Each depth used once: two rgb images competing for one depth image.
        assert_eq!(associate(&ms(&[100, 110]), &ms(&[104]), 20_000_000), [(0, 0)]);
        assert_eq!(associate(&ms(&[100, 103]), &ms(&[104]), 20_000_000), [(1, 0)]);
        // The threshold is strict.
        assert!(associate(&ms(&[0]), &ms(&[20]), 20_000_000).is_empty());
        assert_eq!(associate(&ms(&[0]), &ms(&[19]), 20_000_000), [(0, 0)]);
        assert!(associate(&[], &ms(&[1]), 20_000_000).is_empty());
    }

    #[test]
    fn association_matches_a_brute_force_reference() {
        // associate.py itself, transcribed: all pairs, sorted by (diff, a, b), greedy.
        let brute = |a: &[u64], b: &[u64], max: u64| {
            let mut c: Vec<(u64, u64, u64)> = a
                .iter()
                .flat_map(|&x| b.iter().map(move |&y| (x.abs_diff(y), x, y)))
                .filter(|c| c.0 < max)
                .collect();
            c.sort_unstable();
            let (mut ua, mut ub) = (Vec::new(), Vec::new());
            let mut m = Vec::new();
            for (_, x, y) in c {
                if !ua.contains(&x) && !ub.contains(&y) {
                    ua.push(x);
                    ub.push(y);
                    m.push((x, y));
                }
            }
            m.sort_unstable();
            m
        };
        let mut state = 12345u64;
        for _ in 0..200 {
            let mut draw = |n: usize| {
                let mut v: Vec<u64> = (0..n)
                    .map(|_| {
                        state = crate::rng::mix64(state);
                        state % 1000
                    })
                    .collect();
                v.sort_unstable();
                v.dedup();
                v
            };
            let (a, b) = (draw(12), draw(12));
            let got: Vec<_> = associate(&a, &b, 40).into_iter().map(|(i, j)| (a[i], b[j])).collect();
            assert_eq!(got, brute(&a, &b, 40), "{a:?} {b:?}");
        }
    }

    #[test]
    fn interpolation_between_two_poses() {
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let a = PoseSample {
            stamp_ns: S,
            world_from_camera: WorldFromCamera::from_parts([0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]),
        };
        // 90° about z.
        let b = PoseSample {
            stamp_ns: S + 40_000_000,
            world_from_camera: WorldFromCamera::from_parts([1.0, 2.0, -4.0], [0.0, 0.0, h, h]),
        };
        let g = [a, b];
        let gap = 100_000_000;
        assert_eq!(interpolate(&g, S, gap), Some(a.world_from_camera));
        assert_eq!(interpolate(&g, S + 40_000_000, gap), Some(b.world_from_camera));
        let mid = interpolate(&g, S + 10_000_000, gap).unwrap();
        for (got, want) in mid.translation_m().iter().zip([0.25, 0.5, -1.0]) {
            assert!((got - want).abs() < 1e-12, "{mid:?}");
        }
        // A quarter of the way: 22.5° about z.
        let (s, c) = (std::f64::consts::PI / 16.0).sin_cos();
        for (got, want) in mid.quat_xyzw().iter().zip([0.0, 0.0, s, c]) {
            assert!((got - want).abs() < 1e-12, "{mid:?}");
        }
        // Outside the trajectory, or across a gap wider than allowed: no pose.
        assert_eq!(interpolate(&g, S - 1, gap), None);
        assert_eq!(interpolate(&g, S + 40_000_001, gap), None);
        assert_eq!(interpolate(&g, S + 1, 39_999_999), None);
        assert_eq!(interpolate(&[], S, gap), None);
    }

    #[test]
    fn slerp_takes_the_short_arc() {
        let q = [0.0, 0.0, 0.0, 1.0];
        // -q is the same rotation: halfway is still the identity, not a 180° turn.
        let s = slerp(q, [0.0, 0.0, 0.0, -1.0], 0.5);
        assert!((s[3].abs() - 1.0).abs() < 1e-12, "{s:?}");
        let s = slerp(q, [0.0, 0.0, 1e-4, 1.0], 0.5);
        assert!((s.iter().map(|c| c * c).sum::<f64>() - 1.0).abs() < 1e-12);
    }
}
