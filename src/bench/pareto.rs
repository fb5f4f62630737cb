//! The Pareto front of (cost, error) points, both to be minimised: the settings
//! no other setting beats on both counts. The sweep marks them in its tables
//! and plots, so a reader sees at once which settings are worth considering.

/// Whether each point is on the Pareto front of `points` (cost, error), both
/// smaller-is-better. A point is off the front when another point is no worse
/// in both and strictly better in at least one. Equal points (duplicates) do
/// not dominate each other, so all copies of a front point are on the front.
/// A point with a NaN coordinate is never on the front and dominates nothing.
pub fn front(points: &[(f64, f64)]) -> Vec<bool> {
    let valid = |p: &(f64, f64)| !p.0.is_nan() && !p.1.is_nan();
    points
        .iter()
        .map(|p| {
            valid(p)
                && !points
                    .iter()
                    .filter(|q| valid(q))
                    .any(|q| q.0 <= p.0 && q.1 <= p.1 && (q.0 < p.0 || q.1 < p.1))
        })
        .collect()
}

/// Indices of the front points sorted by cost, then error: the order in which
/// a plot joins them into a staircase.
pub fn front_in_order(points: &[(f64, f64)]) -> Vec<usize> {
    let on = front(points);
    let mut idx: Vec<usize> = (0..points.len()).filter(|&i| on[i]).collect();
    idx.sort_by(|&a, &b| {
        points[a]
            .0
            .total_cmp(&points[b].0)
            .then(points[a].1.total_cmp(&points[b].1))
    });
    idx
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fixed_set_gives_the_known_front() {
        // (1,5) (2,3) (4,1) form the front; (3,4) is beaten by (2,3); (5,1) by (4,1).
        let pts = [(3.0, 4.0), (1.0, 5.0), (2.0, 3.0), (5.0, 1.0), (4.0, 1.0)];
        assert_eq!(front(&pts), vec![false, true, true, false, true]);
        assert_eq!(front_in_order(&pts), vec![1, 2, 4]);
    }

    #[test]
    fn ties_duplicates_single_and_empty() {
        // Equal cost, larger error: dominated. Equal error, larger cost: dominated.
        assert_eq!(front(&[(1.0, 2.0), (1.0, 3.0)]), vec![true, false]);
        assert_eq!(front(&[(2.0, 1.0), (1.0, 1.0)]), vec![false, true]);
        // Duplicates stay together on the front.
        assert_eq!(
            front(&[(1.0, 1.0), (1.0, 1.0), (2.0, 2.0)]),
            vec![true, true, false]
        );
        assert_eq!(front(&[(7.0, 7.0)]), vec![true]);
        assert!(front(&[]).is_empty());
    }

    #[test]
    fn nan_is_never_on_the_front() {
        assert_eq!(front(&[(f64::NAN, 0.0), (1.0, 1.0)]), vec![false, true]);
        assert_eq!(front(&[(1.0, f64::NAN)]), vec![false]);
    }
}
