//! Image localization on a map: Eqs. (7)–(10) of Sousa & Bassani.
//!
//! ```text
//! (8)  ω_ji = 1 / (1 + exp((δ_ji − mean_i δ_j) / (s (max_i δ_j − min_i δ_j))))   if max ≠ min, else 1
//! (10) D_ω(x, c_j) = sqrt(Σ_i ω_ji (x_i − c_ji)²)
//! (9)  ac_j(x) = ‖ω_j‖₁ / (D_ω(x, c_j) + ‖ω_j‖₁ + ε)
//! (7)  location(x) = argmax_j ac_j(x)                                      (ties: lower index)
//! ```
//!
//! s > 0 is the slope. Components whose δ_j is large — features that vary among the views a node
//! consolidated — weigh less in the distance.
//!
//! Many queries at once are one matrix product: D_ω² = Σ ω x² − 2 Σ (ω∘c) x + Σ ω c², that is
//! `[x², x] · [ω_j, −2 ω_j∘c_j]ᵀ + Σ ω_j c_j²`, a product of (queries × 2m) by (2m × nodes) (see
//! `matmul.rs`). The [`Localizer`] keeps the per-node rows and sums, refreshed only for the nodes
//! whose c or δ changed.
//!
//! The expansion cancels badly exactly where it matters, for an image close to c_j: in f32 at
//! m = 1024 its D_ω² is off by ~1e-3, so D_ω by ~0.03 and the activation by ~1e-4. The product
//! therefore only preselects the 2k + 16 best candidates of each query; their activations are then
//! computed with the direct formula of [`activation`](crate::localize::activation) and ranked. Returned activations are thus
//! exact; a node whose activation is within the product's rounding of the (2k + 16)-th best could
//! be missed, which takes a near-tie among dozens of nodes.

use std::ops::Range;

use rayon::prelude::*;

use crate::matmul::{pack_queries, scores, Panels, NR};
use crate::{Error, Map};

/// The ε of Eq. (9) used by [`Localizer::new`]. ‖ω_j‖₁ > 0 already keeps the denominator positive,
/// so ε only needs to be negligible next to it.
pub const DEFAULT_EPS: f32 = 1e-6;

/// The slope s of Eq. (8) when none is given: the middle, on a log scale, of the range [0.001, 0.1] the
/// paper searched (it reports no single value).
pub const DEFAULT_SLOPE: f32 = 0.01;

/// Eq. (8): the relevance ω_j of each feature component of a node with average feature distance
/// `delta`, for slope `slope` > 0. Components lie in ]0, 1] (an underflow is raised to the smallest
/// positive f32, so that no component is ever dropped entirely).
pub fn relevance(delta: &[f32], slope: f32) -> Vec<f32> {
    let (min, max) = delta
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &d| {
            (lo.min(d), hi.max(d))
        });
    if delta.is_empty() || min == max {
        return vec![1.0; delta.len()];
    }
    let mean = delta.iter().map(|&d| f64::from(d)).sum::<f64>() / delta.len() as f64;
    let scale = f64::from(slope) * (f64::from(max) - f64::from(min));
    delta
        .iter()
        .map(|&d| {
            let w = 1.0 / (1.0 + ((f64::from(d) - mean) / scale).exp());
            (w as f32).max(f32::MIN_POSITIVE)
        })
        .collect()
}

/// Eq. (10): the weighted distance D_ω(x, c) = sqrt(Σ_i ω_i (x_i − c_i)²), summed in f64 (in four
/// lanes, so that it vectorizes).
pub fn weighted_distance(x: &[f32], c: &[f32], omega: &[f32]) -> f32 {
    let term =
        |((&x, &c), &w): ((&f32, &f32), &f32)| f64::from(w) * (f64::from(x) - f64::from(c)).powi(2);
    let mut lanes = [0.0f64; 4];
    let (x4, c4, w4) = (x.chunks_exact(4), c.chunks_exact(4), omega.chunks_exact(4));
    let tail: f64 = x4
        .remainder()
        .iter()
        .zip(c4.remainder())
        .zip(w4.remainder())
        .map(term)
        .sum();
    for ((x, c), w) in x4.zip(c4).zip(w4) {
        for (lane, t) in lanes.iter_mut().zip(x.iter().zip(c).zip(w).map(term)) {
            *lane += t;
        }
    }
    (lanes.iter().sum::<f64>() + tail).sqrt() as f32
}

/// Eq. (9): the activation ‖ω‖₁ / (D_ω(x, c) + ‖ω‖₁ + ε) of a node with features `c` and relevance
/// `omega` for the image features `x`; ‖ω‖₁ / (‖ω‖₁ + ε) at most, reached when x = c.
pub fn activation(x: &[f32], c: &[f32], omega: &[f32], eps: f32) -> f32 {
    activation_of(weighted_distance(x, c, omega), norm1(omega), eps)
}

/// ‖ω‖₁ (ω > 0).
fn norm1(omega: &[f32]) -> f64 {
    omega.iter().map(|&w| f64::from(w)).sum()
}

/// Eq. (9) from D_ω and ‖ω‖₁.
fn activation_of(distance: f32, norm1: f64, eps: f32) -> f32 {
    (norm1 / (f64::from(distance) + norm1 + f64::from(eps))) as f32
}

/// Queries per block: the unit of parallel work when there are many.
const QUERY_TILE: usize = 256;
/// Node panels per tile: one query block's scores against them stay in cache.
const PANELS_PER_TILE: usize = 32;

/// Localizes images on a map (Eqs. (7)–(10)) with the per-node products precomputed.
#[derive(Debug, Clone)]
pub struct Localizer {
    m: usize,
    slope: f32,
    eps: f32,
    /// Per node, 2m values, packed for the product: ω_j, then −2 ω_j∘c_j.
    rows: Panels,
    /// ω_j per node.
    omega: Vec<f32>,
    /// c_j per node, for the exact activations of the finalists.
    c: Vec<f32>,
    /// ‖ω_j‖₁ per node, and rounded to f32 for the preselection.
    norm1: Vec<f64>,
    norm1_f32: Vec<f32>,
    /// Σ_i ω_ji c_ji² per node.
    bias: Vec<f32>,
    len: usize,
}

impl Localizer {
    /// A localizer for `map` with slope `slope` > 0 and ε = [`DEFAULT_EPS`].
    pub fn new(map: &Map, slope: f32) -> Result<Localizer, Error> {
        Localizer::with_eps(map, slope, DEFAULT_EPS)
    }

    /// A localizer for `map` with slope `slope` > 0 and the ε ≥ 0 of Eq. (9).
    pub fn with_eps(map: &Map, slope: f32, eps: f32) -> Result<Localizer, Error> {
        if !(slope.is_finite() && slope > 0.0) {
            return Err(Error::InvalidParam {
                name: "slope",
                value: slope.into(),
                expected: "a finite number > 0",
            });
        }
        if !(eps.is_finite() && eps >= 0.0) {
            return Err(Error::InvalidParam {
                name: "eps",
                value: eps.into(),
                expected: "a finite number >= 0",
            });
        }
        let m = map.feature_dims();
        let mut localizer = Localizer {
            m,
            slope,
            eps,
            rows: Panels::new(2 * m),
            omega: Vec::new(),
            c: Vec::new(),
            norm1: Vec::new(),
            norm1_f32: Vec::new(),
            bias: Vec::new(),
            len: 0,
        };
        localizer.refresh(map, &[]);
        Ok(localizer)
    }

    /// Brings the localizer up to date with `map` after steps: recomputes the nodes in `changed`
    /// (those that consolidated, from [`crate::Step::consolidated`]) and adds the nodes inserted since.
    /// Panics if `map` has another feature dimension, fewer nodes than before, or `changed` names a
    /// node it does not have.
    pub fn refresh(&mut self, map: &Map, changed: &[usize]) {
        assert_eq!(map.feature_dims(), self.m, "refresh: another map");
        let old = self.len;
        let n = map.len();
        assert!(n >= old, "refresh: the map lost nodes");
        self.rows.resize(n);
        self.omega.resize(n * self.m, 0.0);
        self.c.resize(n * self.m, 0.0);
        self.norm1.resize(n, 0.0);
        self.norm1_f32.resize(n, 0.0);
        self.bias.resize(n, 0.0);
        self.len = n;
        let mut row = vec![0.0; 2 * self.m];
        for &j in changed.iter().filter(|&&j| j < old) {
            self.compute(map, j, &mut row);
        }
        for j in old..n {
            self.compute(map, j, &mut row);
        }
    }

    fn compute(&mut self, map: &Map, j: usize, row: &mut [f32]) {
        let m = self.m;
        let node = map.node(j);
        let omega = relevance(node.delta, self.slope);
        let (w_part, wc_part) = row.split_at_mut(m);
        let mut bias = 0.0f64;
        for (((&w, &c), wr), wcr) in omega.iter().zip(node.c).zip(w_part).zip(wc_part) {
            *wr = w;
            *wcr = -2.0 * w * c;
            bias += f64::from(w) * f64::from(c) * f64::from(c);
        }
        self.rows.set(j, row);
        self.norm1[j] = norm1(&omega);
        self.norm1_f32[j] = self.norm1[j] as f32;
        self.bias[j] = bias as f32;
        self.omega[j * m..(j + 1) * m].copy_from_slice(&omega);
        self.c[j * m..(j + 1) * m].copy_from_slice(node.c);
    }

    /// The number of nodes the localizer knows.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether the localizer knows no node.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// ω_j of Eq. (8) as the localizer holds it.
    pub fn relevance_of(&self, j: usize) -> &[f32] {
        &self.omega[j * self.m..(j + 1) * self.m]
    }

    /// Eq. (7) for a batch: for each query (`queries` is q × m, row-major) its `k` nodes of highest
    /// activation (Eq. (9)), highest first, ties to the lower index; fewer when the map is smaller.
    /// Runs on rayon's thread pool. See the module docs for how the product preselects candidates.
    pub fn top_k(&self, queries: &[f32], k: usize) -> Result<Vec<Vec<(usize, f32)>>, Error> {
        let m = self.m;
        if !queries.len().is_multiple_of(m) {
            return Err(Error::QueryLength {
                len: queries.len(),
                m,
            });
        }
        if let Some(index) = queries.iter().position(|x| !x.is_finite()) {
            return Err(Error::NonFinite {
                what: "query features",
                index,
                value: queries[index].into(),
            });
        }
        let q = queries.len() / m;
        if k == 0 || self.is_empty() {
            return Ok(vec![Vec::new(); q]);
        }
        let blocks: Vec<Vec<Vec<(usize, f32)>>> = tiles(q, QUERY_TILE)
            .into_par_iter()
            .map(|rows| self.top_k_block(&queries[rows.start * m..rows.end * m], k))
            .collect();
        Ok(blocks.into_iter().flatten().collect())
    }

    fn top_k_block(&self, queries: &[f32], k: usize) -> Vec<Vec<(usize, f32)>> {
        let m = self.m;
        let q = queries.len() / m;
        // [x², x] per query, matching the [ω, −2 ω∘c] rows.
        let mut lhs = vec![0.0f32; q * 2 * m];
        for (x, out) in queries.chunks_exact(m).zip(lhs.chunks_exact_mut(2 * m)) {
            let (sq, lin) = out.split_at_mut(m);
            for ((&x, s), l) in x.iter().zip(sq).zip(lin) {
                *s = x * x;
                *l = x;
            }
        }
        let lhs = pack_queries(&lhs, 2 * m);
        let pool = 2 * k + 16;
        tiles(self.len.div_ceil(NR), PANELS_PER_TILE)
            .into_par_iter()
            .map(|panels| self.top_k_tile(&lhs, q, panels, pool))
            .reduce_with(|mut a, b| {
                for (a, b) in a.iter_mut().zip(b) {
                    a.merge(b);
                }
                a
            })
            .expect("a localizer with nodes has at least one node tile")
            .into_iter()
            .zip(queries.chunks_exact(m))
            .map(|(mut best, x)| {
                best.compact();
                let mut exact: Vec<(usize, f32)> = best
                    .items
                    .into_iter()
                    .map(|(j, _)| (j, self.activation(x, j)))
                    .collect();
                exact.sort_unstable_by(order);
                exact.truncate(k);
                exact
            })
            .collect()
    }

    /// Eq. (9) for node `j` by the direct formula, bit for bit what [`activation`](crate::localize::activation) gives.
    fn activation(&self, x: &[f32], j: usize) -> f32 {
        let c = &self.c[j * self.m..(j + 1) * self.m];
        let d = weighted_distance(x, c, self.relevance_of(j));
        activation_of(d, self.norm1[j], self.eps)
    }

    /// The `pool` best candidates per query among the nodes of `panels`, by the expanded D_ω².
    fn top_k_tile(&self, lhs: &[f32], q: usize, panels: Range<usize>, pool: usize) -> Vec<Best> {
        let width = panels.len() * NR;
        let nodes = panels.start * NR..(panels.end * NR).min(self.len);
        let mut dots = vec![0.0f32; q * width];
        scores(lhs, q, &self.rows, panels, &mut dots);
        let norm1 = &self.norm1_f32[nodes.clone()];
        let bias = &self.bias[nodes.clone()];
        dots.chunks_exact_mut(width)
            .map(|row| {
                let row = &mut row[..nodes.len()];
                // Eq. (9) in f32 for the whole row first, so that the loop vectorizes.
                for ((s, &w), &b) in row.iter_mut().zip(norm1).zip(bias) {
                    // Cancellation can leave a tiny negative D² when x ≈ c_j.
                    let d = (*s + b).max(0.0).sqrt();
                    *s = w / (d + w + self.eps);
                }
                let mut best = Best::new(pool);
                for (j, &ac) in nodes.clone().zip(row.iter()) {
                    best.offer(j, ac);
                }
                best
            })
            .collect()
    }
}

/// `0..len` cut into ranges of `size`.
fn tiles(len: usize, size: usize) -> Vec<Range<usize>> {
    (0..len.div_ceil(size))
        .map(|t| t * size..((t + 1) * size).min(len))
        .collect()
}

/// The `k` best (node, activation) pairs offered so far: higher activation first, then lower index.
/// Candidates that cannot beat the current k-th are rejected with one comparison; the buffer is cut
/// back to k when it doubles, so offering n candidates costs O(n) whatever k is.
struct Best {
    k: usize,
    items: Vec<(usize, f32)>,
    worst: Option<(usize, f32)>,
}

fn order(a: &(usize, f32), b: &(usize, f32)) -> std::cmp::Ordering {
    b.1.total_cmp(&a.1).then(a.0.cmp(&b.0))
}

impl Best {
    fn new(k: usize) -> Best {
        Best {
            k,
            items: Vec::new(),
            worst: None,
        }
    }

    fn offer(&mut self, j: usize, ac: f32) {
        if let Some(worst) = self.worst {
            if order(&(j, ac), &worst).is_ge() {
                return;
            }
        }
        self.items.push((j, ac));
        if self.items.len() >= 2 * self.k.max(8) {
            self.compact();
        }
    }

    fn compact(&mut self) {
        if self.items.len() > self.k {
            self.items.select_nth_unstable_by(self.k - 1, order);
            self.items.truncate(self.k);
        }
        if self.items.len() == self.k {
            self.worst = self.items.iter().copied().max_by(order);
        }
    }

    fn merge(&mut self, other: Best) {
        for (j, ac) in other.items {
            self.offer(j, ac);
        }
    }
}
