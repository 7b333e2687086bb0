//! Eqs. (7)–(10): hand-computed values, properties, and the batched GEMM path against the direct
//! per-pair formulas.

use approx::assert_relative_eq;
use proptest::prelude::*;
use topomap_mapper::localize::{activation, relevance, weighted_distance, DEFAULT_EPS};
use topomap_mapper::{Error, Localizer, Map, MapParts, Params};

/// f32 evaluation of a handful of terms.
const HAND: f32 = 1e-6;
/// The batched path against the per-pair reference (the documented bound).
const BATCHED: f32 = 1e-5;

/// A map with the given c and δ rows (m = `c[0].len()`), nodes 1 m apart on a line.
fn map_with(c: &[Vec<f32>], delta: &[Vec<f32>]) -> Map {
    let m = c[0].len();
    Map::from_parts(MapParts {
        params: Params::default(),
        position_dims: 2,
        feature_dims: m,
        positions: (0..c.len()).flat_map(|j| [j as f64, 0.0]).collect(),
        c: c.concat(),
        delta: delta.concat(),
        last: vec![None; c.len()],
        edges: vec![],
        last_visited: None,
        steps: c.len() as u64,
    })
    .unwrap()
}

#[test]
fn hand_computed_relevance_distance_activation() {
    // δ = [0, 1, 2], s = 1: mean 1, max − min = 2, so the exponents are (δ − 1)/2 = [−0.5, 0, 0.5]:
    // ω = [1/(1 + e^−0.5), 1/2, 1/(1 + e^0.5)] = [0.622459, 0.5, 0.377541], ‖ω‖₁ = 1.5.
    let omega = relevance(&[0.0, 1.0, 2.0], 1.0);
    for (w, want) in omega.iter().zip([0.622_459_3, 0.5, 0.377_540_7]) {
        assert_relative_eq!(*w, want, epsilon = HAND);
    }
    // s = 0.5 doubles the exponents: [1/(1 + e^−1), 1/2, 1/(1 + e)] = [0.731059, 0.5, 0.268941].
    let steep = relevance(&[0.0, 1.0, 2.0], 0.5);
    for (w, want) in steep.iter().zip([0.731_058_6, 0.5, 0.268_941_4]) {
        assert_relative_eq!(*w, want, epsilon = HAND);
    }
    // Uniform δ: max = min, ω = 1.
    assert_eq!(relevance(&[0.3, 0.3], 1.0), [1.0, 1.0]);
    // c = [1, 2, 3], x = [2, 2, 5]: x − c = [1, 0, 2],
    // D_ω² = 0.622459·1 + 0.5·0 + 0.377541·4 = 2.132622, D_ω = 1.460350.
    let (x, c) = ([2.0, 2.0, 5.0], [1.0, 2.0, 3.0]);
    assert_relative_eq!(weighted_distance(&x, &c, &omega), 1.460_35, epsilon = HAND);
    // ac = 1.5 / (1.460350 + 1.5 + 1e−6) = 0.506697.
    assert_relative_eq!(
        activation(&x, &c, &omega, 1e-6),
        0.506_696_7,
        epsilon = HAND
    );

    // The localizer gives the same through the matrix products.
    let map = map_with(&[c.to_vec()], &[vec![0.0, 1.0, 2.0]]);
    let loc = Localizer::with_eps(&map, 1.0, 1e-6).unwrap();
    let top = loc.top_k(&x, 3).unwrap();
    assert_eq!(top.len(), 1);
    assert_eq!(top[0].len(), 1);
    assert_eq!(top[0][0].0, 0);
    assert_relative_eq!(top[0][0].1, 0.506_696_7, epsilon = HAND);
}

#[test]
fn ranking_ties_and_sizes() {
    // Nodes 0 and 2 are identical; node 1 sits on the query: 1 first, then 0 before 2.
    let c = vec![vec![0.0, 0.0], vec![1.0, 1.0], vec![0.0, 0.0]];
    let map = map_with(&c, &vec![vec![0.0, 0.0]; 3]);
    let loc = Localizer::new(&map, 1.0).unwrap();
    let top = loc.top_k(&[1.0, 1.0, 0.0, 0.0], 5).unwrap();
    let order: Vec<Vec<usize>> = top
        .iter()
        .map(|t| t.iter().map(|p| p.0).collect())
        .collect();
    assert_eq!(order, [vec![1, 0, 2], vec![0, 2, 1]]);
    // x = c_1, ω = 1: ac = 2 / (0 + 2 + ε).
    assert_relative_eq!(top[0][0].1, 2.0 / (2.0 + DEFAULT_EPS), epsilon = HAND);
    assert_eq!(loc.top_k(&[1.0, 1.0], 1).unwrap(), [vec![top[0][0]]]);
    assert_eq!(loc.top_k(&[1.0, 1.0], 0).unwrap(), [vec![]]);
    assert!(loc.top_k(&[], 3).unwrap().is_empty());

    let empty = Map::new(Params::default(), 2, 2).unwrap();
    let loc = Localizer::new(&empty, 1.0).unwrap();
    assert!(loc.is_empty());
    assert_eq!(loc.top_k(&[1.0, 1.0], 3).unwrap(), [vec![]]);
}

#[test]
fn bad_slope_and_queries_are_errors() {
    let map = map_with(&[vec![0.0, 0.0]], &[vec![0.0, 0.0]]);
    for slope in [0.0, -1.0, f32::NAN, f32::INFINITY] {
        let err = Localizer::new(&map, slope).unwrap_err();
        assert!(
            matches!(err, Error::InvalidParam { name: "slope", .. }),
            "{err:?}"
        );
    }
    assert!(Localizer::with_eps(&map, 1.0, -1.0).is_err());
    let loc = Localizer::new(&map, 1.0).unwrap();
    assert_eq!(
        loc.top_k(&[1.0, 2.0, 3.0], 1).unwrap_err(),
        Error::QueryLength { len: 3, m: 2 }
    );
    let err = loc.top_k(&[1.0, 2.0, 3.0, f32::NAN], 1).unwrap_err();
    assert!(
        matches!(
            err,
            Error::NonFinite {
                what: "query features",
                index: 3,
                ..
            }
        ),
        "{err:?}"
    );
}

/// Deterministic pseudo-random numbers in [0, 1) for the large fixtures (xorshift64*).
struct Lcg(u64);

impl Lcg {
    fn next(&mut self) -> f32 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 40) as f32 / (1u64 << 24) as f32
    }
}

/// Every activation of the batched path against the per-pair reference, on a map larger than one
/// tile in both directions, with queries far from and close to (c_j plus 1 % noise) the nodes.
#[test]
fn batched_matches_per_pair_reference() {
    let (nodes, m, q) = (2_300, 24, 700);
    let mut rng = Lcg(0x1234_5678_9abc_def1);
    let c: Vec<Vec<f32>> = (0..nodes)
        .map(|_| (0..m).map(|_| 3.0 * rng.next()).collect())
        .collect();
    let delta: Vec<Vec<f32>> = (0..nodes)
        .map(|j| {
            (0..m)
                .map(|_| if j % 7 == 0 { 0.5 } else { rng.next() })
                .collect()
        })
        .collect();
    let map = map_with(&c, &delta);
    let slope = 0.8;
    let loc = Localizer::new(&map, slope).unwrap();
    let mut queries = Vec::new();
    for i in 0..q {
        let base = &c[(i * 37) % nodes];
        for &b in base {
            queries.push(if i % 2 == 0 {
                3.0 * rng.next()
            } else {
                b * (1.0 + 0.01 * (rng.next() - 0.5))
            });
        }
    }
    let omega: Vec<Vec<f32>> = delta.iter().map(|d| relevance(d, slope)).collect();
    let k = 5;
    let top = loc.top_k(&queries, k).unwrap();
    assert_eq!(top.len(), q);
    for (i, ranked) in top.iter().enumerate() {
        let x = &queries[i * m..(i + 1) * m];
        let mut reference: Vec<(usize, f32)> = (0..nodes)
            .map(|j| (j, activation(x, &c[j], &omega[j], DEFAULT_EPS)))
            .collect();
        reference.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
        assert_eq!(ranked.len(), k);
        // Rank by rank the same activations; the nodes too unless two activations tie within 1e-5.
        for (r, (&(j, ac), &(rj, rac))) in ranked.iter().zip(&reference).enumerate() {
            assert_relative_eq!(ac, rac, max_relative = BATCHED);
            let near_tie = |o: usize| {
                reference
                    .get(o)
                    .is_some_and(|p| (p.1 - rac).abs() <= rac * BATCHED)
            };
            assert!(
                j == rj || near_tie(r + 1) || (r > 0 && near_tie(r - 1)),
                "query {i} rank {r}"
            );
        }
        // A single query gets the same answer as inside a batch.
        if i % 50 == 0 {
            assert_eq!(loc.top_k(x, k).unwrap()[0], *ranked);
        }
    }
    // k beyond the node count ranks every node once.
    let all = loc.top_k(&queries[..m], nodes + 10).unwrap();
    let mut seen: Vec<usize> = all[0].iter().map(|p| p.0).collect();
    seen.sort_unstable();
    assert_eq!(seen, (0..nodes).collect::<Vec<_>>());
}

#[test]
fn refresh_matches_a_fresh_localizer() {
    let p = Params {
        tau: 0.0,
        ..Params::default()
    };
    let mut map = Map::new(p, 2, 4).unwrap();
    let mut rng = Lcg(99);
    let mut loc = Localizer::new(&map, 1.0).unwrap();
    let mut queries = Vec::new();
    for k in 0..400 {
        let s = [f64::from(rng.next()) * 6.0, f64::from(rng.next()) * 6.0];
        let v: Vec<f32> = (0..4).map(|_| rng.next()).collect();
        if k % 40 == 0 {
            queries.extend_from_slice(&v);
        }
        let step = map.step(&s, &v).unwrap();
        loc.refresh(&map, &step.consolidated);
        if k % 100 == 99 {
            let fresh = Localizer::new(&map, 1.0).unwrap();
            assert_eq!(loc.len(), map.len());
            for j in 0..map.len() {
                assert_eq!(loc.relevance_of(j), fresh.relevance_of(j));
            }
            assert_eq!(
                loc.top_k(&queries, 3).unwrap(),
                fresh.top_k(&queries, 3).unwrap()
            );
        }
    }
}

fn arb_node() -> impl Strategy<Value = (Vec<f32>, Vec<f32>)> {
    (
        prop::collection::vec(-5.0f32..5.0, 6),
        prop::collection::vec(0.0f32..3.0, 6),
    )
}

proptest! {
    #[test]
    fn relevance_lies_in_zero_one(delta in prop::collection::vec(0.0f32..100.0, 1..40), slope in 1e-3f32..100.0) {
        for w in relevance(&delta, slope) {
            prop_assert!(w > 0.0 && w <= 1.0, "ω = {w}");
        }
    }

    #[test]
    fn image_equal_to_uniform_node_activates_it_maximally(
        nodes in prop::collection::vec(arb_node(), 1..20),
        pick in any::<prop::sample::Index>(),
        level in 0.0f32..3.0,
        x in prop::collection::vec(-5.0f32..5.0, 6),
    ) {
        let j = pick.index(nodes.len());
        let (c, mut delta): (Vec<Vec<f32>>, Vec<Vec<f32>>) = nodes.into_iter().unzip();
        delta[j] = vec![level; 6];
        let map = map_with(&c, &delta);
        let loc = Localizer::new(&map, 1.0).unwrap();
        let omega = relevance(&delta[j], 1.0);
        let peak = activation(&c[j], &c[j], &omega, DEFAULT_EPS);
        // ω = 1 everywhere: ac = m / (0 + m + ε), the largest activation any node can reach.
        prop_assert_eq!(peak, 6.0 / (6.0 + DEFAULT_EPS));
        prop_assert!(activation(&x, &c[j], &omega, DEFAULT_EPS) <= peak);
        let top = &loc.top_k(&c[j], 1).unwrap()[0];
        prop_assert!(top[0].0 == j || top[0].1 >= peak * (1.0 - BATCHED));
        prop_assert!(top[0].0 <= j || top[0].1 < peak * (1.0 + BATCHED));
        prop_assert!((top[0].1 - peak).abs() <= peak * BATCHED);
    }
}
