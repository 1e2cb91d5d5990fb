//! The adjusted Rand index (Hubert & Arabie 1985) between two labellings of the same points:
//! 1 for identical partitions (up to renaming), about 0 for chance agreement. DBSCAN noise is
//! passed as an ordinary label (−1 on both sides), i.e. the noise points form one group, so
//! calling a point noise on one side and clustered on the other counts as disagreement.

use std::collections::HashMap;

/// Pairs among `n` items, as a float (exact below 2⁵³).
fn pairs(n: u64) -> f64 {
    n as f64 * n.saturating_sub(1) as f64 / 2.0
}

/// The adjusted Rand index of labellings `a` and `b`; `None` when their lengths differ.
/// Two partitions with no pair structure to compare (fewer than two points, or both all in one
/// group, or both all singletons) agree perfectly: 1.
pub fn adjusted_rand_index(a: &[i64], b: &[i64]) -> Option<f64> {
    if a.len() != b.len() {
        return None;
    }
    let mut cells: HashMap<(i64, i64), u64> = HashMap::new();
    let mut rows: HashMap<i64, u64> = HashMap::new();
    let mut cols: HashMap<i64, u64> = HashMap::new();
    for (&x, &y) in a.iter().zip(b) {
        *cells.entry((x, y)).or_default() += 1;
        *rows.entry(x).or_default() += 1;
        *cols.entry(y).or_default() += 1;
    }
    let index: f64 = cells.values().map(|&n| pairs(n)).sum();
    let sum_a: f64 = rows.values().map(|&n| pairs(n)).sum();
    let sum_b: f64 = cols.values().map(|&n| pairs(n)).sum();
    let total = pairs(a.len() as u64);
    if total == 0.0 {
        return Some(1.0);
    }
    let expected = sum_a * sum_b / total;
    let max = (sum_a + sum_b) / 2.0;
    if max == expected {
        return Some(1.0);
    }
    Some((index - expected) / (max - expected))
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;

    #[test]
    fn known_values() {
        // scikit-learn's documented examples of adjusted_rand_score.
        assert_eq!(adjusted_rand_index(&[0, 0, 1, 1], &[1, 1, 0, 0]), Some(1.0));
        let v = adjusted_rand_index(&[0, 0, 1, 2], &[0, 0, 1, 1]).unwrap();
        assert!((v - 0.571_428_571_428_571_5).abs() < 1e-12, "{v}");
        let v = adjusted_rand_index(&[0, 0, 1, 1], &[0, 0, 1, 2]).unwrap();
        assert!((v - 0.571_428_571_428_571_5).abs() < 1e-12, "{v}");
        assert_eq!(adjusted_rand_index(&[0, 0, 0, 0], &[0, 1, 2, 3]), Some(0.0));
        // Every pair disagrees: below chance.
        let v = adjusted_rand_index(&[0, 0, 1, 1], &[0, 1, 0, 1]).unwrap();
        assert!((v + 0.5).abs() < 1e-12, "{v}");
        // Noise (−1) is one group like any other label.
        assert_eq!(adjusted_rand_index(&[-1, -1, 3, 3, 3], &[-1, -1, 0, 0, 0]), Some(1.0));
        let v = adjusted_rand_index(&[-1, -1, 3, 3, 3], &[-1, 0, 0, 0, 0]).unwrap();
        assert!(v < 1.0 && v > 0.0, "{v}");
        assert_eq!(adjusted_rand_index(&[], &[]), Some(1.0));
        assert_eq!(adjusted_rand_index(&[5, 5], &[1, 1]), Some(1.0));
        assert_eq!(adjusted_rand_index(&[1], &[1, 2]), None);
    }
}
