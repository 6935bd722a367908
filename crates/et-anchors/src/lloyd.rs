//! scikit-learn's k-means (`KMeans(init="k-means++", algorithm="lloyd")`), which the reference
//! code calls for its anchors: greedy k-means++ seeding with `2 + ⌊ln S⌋` candidates per centre,
//! Lloyd iterations that stop on unchanged labels or on a summed squared centre shift of at most
//! `tolerance` × the data's mean per-feature variance, a final assignment when that stop was not a
//! strict convergence, empty clusters moved to the points farthest from their centres, and the run
//! of lowest inertia kept (a later run must be strictly lower *and* a different clustering).
//!
//! The data are centred on their mean first, as scikit-learn does for dense input, so that the
//! distances keep their precision far from the origin.

use ndarray::{Array2, ArrayView2, Axis};
use rand_xoshiro::Xoshiro256Plus;
use rand_xoshiro::rand_core::{RngCore, SeedableRng};

/// Squared Euclidean distance of two equally long slices.
fn squared_distance(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// A uniform draw from `[0, 1)` with 53 random bits.
fn uniform(rng: &mut Xoshiro256Plus) -> f64 {
    (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// Row-major points, `n` rows of `dim` values.
struct Points<'a> {
    values: &'a [f64],
    dim: usize,
}

impl Points<'_> {
    fn len(&self) -> usize {
        self.values.len() / self.dim
    }
    fn row(&self, i: usize) -> &[f64] {
        &self.values[i * self.dim..(i + 1) * self.dim]
    }
}

/// The index `i` with `cumulative[i - 1] ≤ value < cumulative[i]`, clipped to the last index
/// (NumPy's `searchsorted(side="left")` followed by scikit-learn's clip).
fn search_sorted(cumulative: &[f64], value: f64) -> usize {
    cumulative.partition_point(|&c| c < value).min(cumulative.len() - 1)
}

/// Greedy k-means++: each new centre is the best of `2 + ⌊ln S⌋` candidates drawn with probability
/// proportional to the squared distance to the nearest centre so far.
fn kmeans_plusplus(points: &Points, n_clusters: usize, rng: &mut Xoshiro256Plus) -> Vec<f64> {
    let (n, dim) = (points.len(), points.dim);
    let trials = 2 + (n_clusters as f64).ln() as usize;
    let mut centers = Vec::with_capacity(n_clusters * dim);
    let first = ((uniform(rng) * n as f64) as usize).min(n - 1);
    centers.extend_from_slice(points.row(first));
    let mut closest: Vec<f64> = (0..n).map(|i| squared_distance(points.row(i), points.row(first))).collect();
    let mut cumulative = vec![0.0; n];
    for _ in 1..n_clusters {
        let mut potential = 0.0;
        for (c, d) in cumulative.iter_mut().zip(&closest) {
            potential += d;
            *c = potential;
        }
        let candidates: Vec<usize> =
            (0..trials).map(|_| search_sorted(&cumulative, uniform(rng) * potential)).collect();
        let mut candidate_rows = vec![0.0; trials * dim];
        for (t, &candidate) in candidates.iter().enumerate() {
            for (d, &v) in points.row(candidate).iter().enumerate() {
                candidate_rows[d * trials + t] = v;
            }
        }
        let mut distances = vec![0.0; n * trials];
        for (i, row) in distances.chunks_exact_mut(trials).enumerate() {
            accumulate_distances(points.row(i), &candidate_rows, row);
        }
        let mut potentials = vec![0.0; trials];
        for (row, &current) in distances.chunks_exact(trials).zip(&closest) {
            for (p, &d) in potentials.iter_mut().zip(row) {
                *p += current.min(d);
            }
        }
        // The first of equal potentials wins, as NumPy's argmin does.
        let best = (1..trials).fold(0, |best, t| if potentials[t] < potentials[best] { t } else { best });
        for (current, row) in closest.iter_mut().zip(distances.chunks_exact(trials)) {
            *current = current.min(row[best]);
        }
        centers.extend_from_slice(points.row(candidates[best]));
    }
    centers
}

/// Adds the squared distances of `point` to centres stored feature-major (`D × distances.len()`)
/// to `distances`. The inner loop runs over contiguous centres (vectorised) and sums the features
/// in the same order as [`squared_distance`].
fn accumulate_distances(point: &[f64], by_feature: &[f64], distances: &mut [f64]) {
    for (&x, feature) in point.iter().zip(by_feature.chunks_exact(distances.len())) {
        for (distance, &c) in distances.iter_mut().zip(feature) {
            let t = x - c;
            *distance += t * t;
        }
    }
}

/// Labels every point with its nearest centre (the first on ties) and returns the inertia.
fn assign(points: &Points, centers: &[f64], labels: &mut [usize]) -> f64 {
    let by_feature = feature_major(centers, points.dim);
    let n_clusters = centers.len() / points.dim;
    // One point at a time, so that its distances stay in cache (a whole N × S matrix costs more
    // in memory traffic than the arithmetic).
    let mut distances = vec![0.0; n_clusters];
    let mut inertia = 0.0;
    for (i, label) in labels.iter_mut().enumerate() {
        distances.fill(0.0);
        accumulate_distances(points.row(i), &by_feature, &mut distances);
        let (mut best, mut best_distance) = (0, f64::INFINITY);
        for (j, &distance) in distances.iter().enumerate() {
            if distance < best_distance {
                (best, best_distance) = (j, distance);
            }
        }
        *label = best;
        inertia += best_distance;
    }
    inertia
}

/// The new centres from the labels; an empty cluster takes the point farthest from its (old)
/// centre, which leaves the cluster it came from.
fn update_centers(points: &Points, centers: &[f64], labels: &[usize], n_clusters: usize) -> Vec<f64> {
    let dim = points.dim;
    let mut sums = vec![0.0; n_clusters * dim];
    let mut counts = vec![0usize; n_clusters];
    for (i, &label) in labels.iter().enumerate() {
        counts[label] += 1;
        for (s, x) in sums[label * dim..(label + 1) * dim].iter_mut().zip(points.row(i)) {
            *s += x;
        }
    }
    let empty: Vec<usize> = (0..n_clusters).filter(|&j| counts[j] == 0).collect();
    if !empty.is_empty() {
        let mut far: Vec<(f64, usize)> = labels
            .iter()
            .enumerate()
            .map(|(i, &label)| (squared_distance(points.row(i), &centers[label * dim..(label + 1) * dim]), i))
            .collect();
        far.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        for (&cluster, &(_, point)) in empty.iter().zip(&far) {
            let from = labels[point];
            let row = points.row(point);
            for d in 0..dim {
                sums[from * dim + d] -= row[d];
                sums[cluster * dim + d] = row[d];
            }
            counts[from] -= 1;
            counts[cluster] = 1;
        }
    }
    for (center, &count) in sums.chunks_exact_mut(dim).zip(&counts) {
        if count > 0 {
            center.iter_mut().for_each(|v| *v /= count as f64);
        }
    }
    sums
}

/// The outcome of one Lloyd run.
struct Clustering {
    centers: Vec<f64>,
    labels: Vec<usize>,
    inertia: f64,
}

/// Centres stored feature-major (`D × S`), the layout [`accumulate_distances`] reads.
fn feature_major(centers: &[f64], dim: usize) -> Vec<f64> {
    let n_clusters = centers.len() / dim;
    let mut by_feature = vec![0.0; centers.len()];
    for (j, center) in centers.chunks_exact(dim).enumerate() {
        for (d, &v) in center.iter().enumerate() {
            by_feature[d * n_clusters + j] = v;
        }
    }
    by_feature
}

/// Hamerly's bounds for Lloyd's assignment step: per point, an upper bound on the distance to its
/// centre and a lower bound on the distance to every other centre. A point whose upper bound is
/// below both its lower bound and half the distance from its centre to the nearest other centre
/// cannot change cluster, so its distances need not be computed. The labels are those of the
/// plain assignment (up to exact ties); most points are skipped after the first iterations.
struct Bounds {
    upper: Vec<f64>,
    lower: Vec<f64>,
}

impl Bounds {
    /// Assigns every point from scratch: labels and both bounds, exact.
    fn new(points: &Points, centers: &[f64], labels: &mut [usize]) -> Self {
        let by_feature = feature_major(centers, points.dim);
        let mut distances = vec![0.0; centers.len() / points.dim];
        let (mut upper, mut lower) = (vec![0.0; labels.len()], vec![0.0; labels.len()]);
        for (i, label) in labels.iter_mut().enumerate() {
            (*label, upper[i], lower[i]) = nearest_two(points.row(i), &by_feature, &mut distances);
        }
        Self { upper, lower }
    }

    /// Re-assigns the points whose bounds do not rule out a change; returns whether any label
    /// changed.
    fn assign(&mut self, points: &Points, centers: &[f64], labels: &mut [usize]) -> bool {
        let (dim, n_clusters) = (points.dim, centers.len() / points.dim);
        let center = |j: usize| &centers[j * dim..(j + 1) * dim];
        let half_gap: Vec<f64> = (0..n_clusters)
            .map(|j| {
                let nearest = (0..n_clusters).filter(|&o| o != j).map(|o| squared_distance(center(j), center(o)));
                0.5 * nearest.fold(f64::INFINITY, f64::min).sqrt()
            })
            .collect();
        let by_feature = feature_major(centers, dim);
        let mut distances = vec![0.0; n_clusters];
        let mut changed = false;
        for (i, label) in labels.iter_mut().enumerate() {
            let bound = half_gap[*label].max(self.lower[i]);
            if self.upper[i] <= bound {
                continue;
            }
            self.upper[i] = squared_distance(points.row(i), center(*label)).sqrt();
            if self.upper[i] <= bound {
                continue;
            }
            let previous = *label;
            (*label, self.upper[i], self.lower[i]) = nearest_two(points.row(i), &by_feature, &mut distances);
            changed |= *label != previous;
        }
        changed
    }

    /// Loosens the bounds by how far each centre moved.
    fn centers_moved(&mut self, old: &[f64], new: &[f64], dim: usize, labels: &[usize]) {
        let moved: Vec<f64> =
            old.chunks_exact(dim).zip(new.chunks_exact(dim)).map(|(a, b)| squared_distance(a, b).sqrt()).collect();
        // The largest move, and the largest of the others, for a point of the largest's cluster.
        let largest = (0..moved.len()).fold(0, |best, j| if moved[j] > moved[best] { j } else { best });
        let runner_up = (0..moved.len()).filter(|&j| j != largest).map(|j| moved[j]).fold(0.0, f64::max);
        for ((upper, lower), &label) in self.upper.iter_mut().zip(&mut self.lower).zip(labels) {
            *upper += moved[label];
            *lower -= if label == largest { runner_up } else { moved[largest] };
        }
    }
}

/// The nearest centre of `point` (the first on ties), its distance and the distance to the
/// second nearest (infinite with one centre).
fn nearest_two(point: &[f64], by_feature: &[f64], distances: &mut [f64]) -> (usize, f64, f64) {
    distances.fill(0.0);
    accumulate_distances(point, by_feature, distances);
    let (mut best, mut first, mut second) = (0, f64::INFINITY, f64::INFINITY);
    for (j, &distance) in distances.iter().enumerate() {
        if distance < first {
            (best, second, first) = (j, first, distance);
        } else if distance < second {
            second = distance;
        }
    }
    (best, first.sqrt(), second.sqrt())
}

/// Lloyd iterations from the given centres (row-major, `S × D`); also returns how many ran.
fn lloyd(points: &Points, mut centers: Vec<f64>, max_iterations: u64, tolerance: f64) -> (Clustering, u64) {
    let (dim, n_clusters) = (points.dim, centers.len() / points.dim);
    let mut labels = vec![0; points.len()];
    let mut bounds: Option<Bounds> = None;
    let (mut strict, mut iterations) = (false, 0);
    while iterations < max_iterations {
        iterations += 1;
        // Unchanged labels (scikit-learn's strict convergence) need a previous assignment.
        let changed = match &mut bounds {
            None => {
                bounds = Some(Bounds::new(points, &centers, &mut labels));
                true
            }
            Some(bounds) => bounds.assign(points, &centers, &mut labels),
        };
        let next = update_centers(points, &centers, &labels, n_clusters);
        let shift = squared_distance(&next, &centers);
        if let Some(bounds) = &mut bounds {
            bounds.centers_moved(&centers, &next, dim, &labels);
        }
        centers = next;
        if !changed {
            strict = true;
            break;
        }
        if shift <= tolerance {
            break;
        }
    }
    let inertia = if strict {
        // The labels already belong to the centres they produced.
        labels.iter().enumerate().map(|(i, &l)| squared_distance(points.row(i), &centers[l * dim..(l + 1) * dim])).sum()
    } else {
        assign(points, &centers, &mut labels)
    };
    (Clustering { centers, labels, inertia }, iterations)
}

/// Whether two labellings are the same partition up to a renaming of the clusters.
fn same_clustering(a: &[usize], b: &[usize], n_clusters: usize) -> bool {
    let mut mapping = vec![usize::MAX; n_clusters];
    a.iter().zip(b).all(|(&x, &y)| {
        if mapping[x] == usize::MAX {
            mapping[x] = y;
        }
        mapping[x] == y
    })
}

/// scikit-learn's k-means on the rows of `points` (see the module documentation).
///
/// # Shapes
/// `points`: `(N, D)` with `N ≥ n_clusters` → centres `(S, D)`.
pub(crate) fn kmeans(
    points: ArrayView2<f64>,
    n_clusters: usize,
    n_runs: usize,
    max_iterations: u64,
    relative_tolerance: f64,
    seed: u64,
) -> Array2<f64> {
    let dim = points.ncols();
    let mean = points.mean_axis(Axis(0)).expect("at least one point");
    let centred = &points - &mean;
    let tolerance = relative_tolerance * centred.var_axis(Axis(0), 0.0).mean().unwrap_or(0.0);
    let values: Vec<f64> = centred.iter().copied().collect();
    let points = Points { values: &values, dim };
    let mut rng = Xoshiro256Plus::seed_from_u64(seed);
    let mut best: Option<Clustering> = None;
    for _ in 0..n_runs {
        let seeds = kmeans_plusplus(&points, n_clusters, &mut rng);
        let (run, _) = lloyd(&points, seeds, max_iterations, tolerance);
        if best.as_ref().is_none_or(|b| run.inertia < b.inertia && !same_clustering(&run.labels, &b.labels, n_clusters))
        {
            best = Some(run);
        }
    }
    let centers = best.expect("at least one run").centers;
    let mut centers = Array2::from_shape_vec((n_clusters, dim), centers).expect("S × D values");
    centers += &mean;
    centers
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::Array2;
    use serde_json::Value;

    fn matrix(value: &Value) -> Array2<f64> {
        let rows: Vec<Vec<f64>> = serde_json::from_value(value.clone()).expect("a list of rows");
        Array2::from_shape_vec((rows.len(), rows[0].len()), rows.concat()).expect("rectangular")
    }

    /// scikit-learn 1.9.1's Lloyd runs from given centres (`scripts/sklearn_kmeans.py fixture`):
    /// the same iterations, labels, centres and inertia, including a run whose far initial centre
    /// empties its cluster and one stopped by `max_iter`.
    #[test]
    fn lloyd_matches_scikit_learn_from_the_same_initial_centres() {
        let fixture: Value =
            serde_json::from_str(include_str!("../tests/fixtures/sklearn-lloyd.json")).expect("valid fixture");
        let points = matrix(&fixture["points"]);
        let mean = points.mean_axis(Axis(0)).expect("points");
        let centred = &points - &mean;
        let values: Vec<f64> = centred.iter().copied().collect();
        let view = Points { values: &values, dim: points.ncols() };
        let cases = fixture["cases"].as_array().expect("cases");
        assert_eq!(cases.len(), 3);
        for (i, case) in cases.iter().enumerate() {
            let init = &matrix(&case["init"]) - &mean;
            let tolerance = case["tol"].as_f64().expect("tol") * centred.var_axis(Axis(0), 0.0).mean().expect("dims");
            let (run, iterations) =
                lloyd(&view, init.iter().copied().collect(), case["max_iter"].as_u64().expect("max_iter"), tolerance);
            assert_eq!(iterations, case["n_iter"].as_u64().expect("n_iter"), "case {i}: iterations");
            let labels: Vec<usize> = serde_json::from_value(case["labels"].clone()).expect("labels");
            assert_eq!(run.labels, labels, "case {i}: labels");
            let expected = matrix(&case["centers"]);
            let got = Array2::from_shape_vec(expected.dim(), run.centers).expect("S × D") + &mean;
            let worst = (&got - &expected).mapv(f64::abs).fold(0.0, |a: f64, &b| a.max(b));
            assert!(worst < 1e-9, "case {i}: centres differ by {worst}");
            let inertia = case["inertia"].as_f64().expect("inertia");
            assert!((run.inertia - inertia).abs() < 1e-9 * inertia, "case {i}: inertia {} vs {inertia}", run.inertia);
        }
    }

    /// Hamerly's bounds only skip work: on overlapping clusters (many points near a boundary) every
    /// iteration's labels and centres equal those of assigning every point afresh.
    #[test]
    fn bounded_lloyd_equals_plain_lloyd() {
        let mut rng = Xoshiro256Plus::seed_from_u64(11);
        let values: Vec<f64> = (0..3000 * 3).map(|_| uniform(&mut rng) + uniform(&mut rng)).collect();
        let points = Points { values: &values, dim: 3 };
        let seeds = kmeans_plusplus(&points, 12, &mut rng);
        let (plain_centers, plain_labels, plain_iterations) = {
            let (mut centers, mut labels, mut previous) = (seeds.clone(), vec![0; points.len()], None);
            let mut iterations = 0;
            while iterations < 300 {
                iterations += 1;
                assign(&points, &centers, &mut labels);
                centers = update_centers(&points, &centers, &labels, 12);
                if previous.as_ref() == Some(&labels) {
                    break;
                }
                previous = Some(labels.clone());
            }
            (centers, labels, iterations)
        };
        let (run, iterations) = lloyd(&points, seeds, 300, 0.0);
        assert!(iterations > 10, "too easy a case: {iterations} iterations");
        assert_eq!(iterations, plain_iterations);
        assert_eq!(run.labels, plain_labels);
        assert_eq!(run.centers, plain_centers);
    }

    #[test]
    fn an_empty_cluster_takes_the_point_farthest_from_its_centre() {
        let values = [0.0, 2.0, 10.0];
        let points = Points { values: &values, dim: 1 };
        let centers = update_centers(&points, &[0.5, 10.0, 100.0], &[0, 0, 1], 3);
        assert_eq!(centers, vec![0.0, 10.0, 2.0]);
    }

    #[test]
    fn kmeans_plusplus_seeds_are_distinct_points_and_repeat_with_the_seed() {
        let values: Vec<f64> = (0..200).map(|i| ((i * 37) % 101) as f64 + (i % 2) as f64 * 500.0).collect();
        let points = Points { values: &values, dim: 2 };
        let seeds = |seed| kmeans_plusplus(&points, 10, &mut Xoshiro256Plus::seed_from_u64(seed));
        let first = seeds(1);
        assert_eq!(first, seeds(1));
        let rows: Vec<&[f64]> = first.chunks_exact(2).collect();
        for (i, row) in rows.iter().enumerate() {
            assert!(values.chunks_exact(2).any(|p| p == *row), "seed {i} is not a data point");
            assert!(rows[..i].iter().all(|r| r != row), "seed {i} repeats an earlier one");
        }
    }

    #[test]
    fn same_clustering_ignores_cluster_names_only() {
        assert!(same_clustering(&[0, 0, 1, 2], &[2, 2, 0, 1], 3));
        assert!(!same_clustering(&[0, 0, 1, 2], &[2, 1, 0, 1], 3));
    }

    #[test]
    fn kmeans_recovers_separated_clusters_and_repeats_with_the_seed() {
        let points =
            Array2::from_shape_fn((300, 2), |(n, d)| (n % 3) as f64 * 50.0 * (d + 1) as f64 + (n as f64 * 0.7).sin());
        let fit = |seed| kmeans(points.view(), 3, 10, 300, 1e-4, seed);
        let centers = fit(5);
        assert_eq!(centers, fit(5));
        let mut firsts: Vec<f64> = centers.column(0).to_vec();
        firsts.sort_by(f64::total_cmp);
        for (got, want) in firsts.iter().zip([0.0, 50.0, 100.0]) {
            assert!((got - want).abs() < 0.5, "{centers}");
        }
    }
}
