//! Property tests of the mapping step's invariants, checked against a brute-force reading of
//! Eqs. (1)–(6) over random parameters and input sequences.

use proptest::prelude::*;
use topomap_mapper::{Map, Params};

const M: usize = 3;

type Input = (Vec<f64>, Vec<f32>);

fn arb_params() -> impl Strategy<Value = Params> {
    (
        0.3f64..2.0,
        0.01f32..0.99,
        0.0f32..3.0,
        0.0f32..=1.0,
        0.01f32..0.99,
        any::<bool>(),
        any::<bool>(),
    )
        .prop_map(
            |(lambda, alpha, tau, gamma, beta, persistence, habituation)| Params {
                lambda,
                alpha,
                tau,
                gamma,
                beta,
                persistence,
                habituation,
            },
        )
}

/// A walk in a 10 m × 10 m box (or cube), with features on a coarse lattice so that repeated
/// vectors (D = 0) happen often.
fn arb_inputs(dims: usize) -> impl Strategy<Value = Vec<Input>> {
    let position = prop::collection::vec(-5.0f64..5.0, dims);
    let features = prop::collection::vec((-4i8..=4).prop_map(|k| f32::from(k) * 0.5), M);
    prop::collection::vec((position, features), 1..60)
}

fn arb_case() -> impl Strategy<Value = (Params, usize, Vec<Input>)> {
    (arb_params(), 2usize..=3).prop_flat_map(|(p, dims)| (Just(p), Just(dims), arb_inputs(dims)))
}

fn dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt()
}

fn sq_dist(a: &[f32], b: &[f32]) -> f64 {
    a.iter().zip(b).map(|(x, y)| f64::from(x - y).powi(2)).sum()
}

fn run(p: Params, dims: usize, inputs: &[Input]) -> Map {
    let mut map = Map::new(p, dims, M).unwrap();
    for (s, v) in inputs {
        map.step(s, v).unwrap();
    }
    map
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn step_matches_brute_force_and_keeps_invariants((p, dims, inputs) in arb_case()) {
        let mut map = Map::new(p, dims, M).unwrap();
        for (s, v) in &inputs {
            let before = map.clone();
            let d: Vec<f64> = (0..before.len()).map(|j| dist(before.node(j).position, s)).collect();
            let within: Vec<usize> = (0..d.len()).filter(|&j| d[j] <= p.lambda).collect();
            let indexed: Vec<usize> = before.nodes_within_lambda(s).iter().map(|&(j, _)| j).collect();
            prop_assert_eq!(&indexed, &within);
            let step = map.step(s, v).unwrap();

            // The node count never decreases, and grows by one exactly when no node is within λ.
            prop_assert_eq!(map.len(), before.len() + usize::from(step.inserted));
            prop_assert_eq!(step.inserted, within.is_empty());
            // After the step the input lies within λ of some node.
            let (_, nearest) = map.nearest(s).unwrap();
            prop_assert!(nearest <= p.lambda);

            if step.inserted {
                prop_assert_eq!(step.winner, before.len());
                let c_eta = map.node(step.winner).c;
                match before.last_visited() {
                    Some(l) if p.persistence => {
                        for i in 0..M {
                            let want = p.gamma * before.node(l).c[i] + (1.0 - p.gamma) * v[i];
                            prop_assert!((c_eta[i] - want).abs() <= 1e-5 * (1.0 + want.abs()));
                        }
                    }
                    _ => prop_assert_eq!(c_eta, &v[..]),
                }
                if let Some(l) = before.last_visited() {
                    prop_assert!(map.neighbors(step.winner).contains(&l));
                }
            } else {
                // Eq. (2): smallest distance, ties to the lower index.
                let w = within.iter().copied().min_by(|&a, &b| d[a].total_cmp(&d[b]).then(a.cmp(&b))).unwrap();
                prop_assert_eq!(step.winner, w);
                // Every node within λ consolidates unless Eq. (5) holds it back.
                for &j in &within {
                    let blocked_d = before.node(j).last.map(|u| sq_dist(v, u));
                    let consolidated = step.consolidated.contains(&j);
                    match blocked_d {
                        Some(dd) if p.habituation => {
                            // Skip the knife edge where f32 and f64 sums may disagree.
                            if (dd - f64::from(p.tau)).abs() > 1e-4 {
                                prop_assert_eq!(consolidated, dd >= f64::from(p.tau));
                            }
                        }
                        _ => prop_assert!(consolidated),
                    }
                }
                prop_assert!(step.consolidated.iter().all(|j| within.contains(j)));
                prop_assert!(step.consolidated.windows(2).all(|w| w[0] < w[1]));
            }

            // Only consolidating nodes' vectors change; positions never do.
            for j in 0..before.len() {
                let (a, b) = (before.node(j), map.node(j));
                prop_assert_eq!(a.position, b.position);
                if step.consolidated.contains(&j) {
                    prop_assert_eq!(b.last, Some(&v[..]));
                    prop_assert!(b.delta.iter().all(|&x| x >= 0.0));
                } else {
                    prop_assert_eq!(a, b);
                }
            }
            prop_assert_eq!(map.last_visited(), Some(step.winner));
            prop_assert_eq!(map.edge_count(), map.edges().count());
        }
    }

    #[test]
    fn tau_zero_never_blocks((p, dims, inputs) in arb_case()) {
        let p = Params { tau: 0.0, habituation: true, ..p };
        let mut map = Map::new(p, dims, M).unwrap();
        for (s, v) in &inputs {
            let within: Vec<usize> =
                (0..map.len()).filter(|&j| dist(map.node(j).position, s) <= p.lambda).collect();
            let step = map.step(s, v).unwrap();
            prop_assert_eq!(step.consolidated, within);
        }
    }

    #[test]
    fn habituation_off_ignores_tau((p, dims, inputs) in arb_case()) {
        let off = run(Params { habituation: false, ..p }, dims, &inputs);
        let zero = run(Params { habituation: true, tau: 0.0, ..p }, dims, &inputs);
        prop_assert_eq!(off.to_parts().c, zero.to_parts().c);
        prop_assert_eq!(off.to_parts().delta, zero.to_parts().delta);
    }

    #[test]
    fn persistence_off_is_gamma_zero((p, dims, inputs) in arb_case()) {
        // c_η = γ c_l + (1 − γ) v with γ = 0 is exactly c_η = v.
        let off = run(Params { persistence: false, ..p }, dims, &inputs);
        let zero = run(Params { persistence: true, gamma: 0.0, ..p }, dims, &inputs);
        prop_assert_eq!(off.to_parts().c, zero.to_parts().c);
    }

    #[test]
    fn resume_continues_identically((p, dims, inputs) in arb_case(), split in 0usize..60) {
        let split = split.min(inputs.len());
        let (a, b) = inputs.split_at(split);
        let mut whole = run(p, dims, a);
        let mut resumed = Map::from_parts(run(p, dims, a).to_parts()).unwrap();
        let mut steps_whole = Vec::new();
        let mut steps_resumed = Vec::new();
        for (s, v) in b {
            steps_whole.push(whole.step(s, v).unwrap());
            steps_resumed.push(resumed.step(s, v).unwrap());
        }
        prop_assert_eq!(steps_whole, steps_resumed);
        prop_assert_eq!(whole.to_parts(), resumed.to_parts());
    }
}

/// A cluster of inputs a few λ across around `origin`: far from the origin (up to the supported ±1e9 m) and
/// with λ from the smallest supported to metres, positions on a lattice of λ / 4 so that exact ties and
/// distances of exactly λ happen.
fn arb_far_case() -> impl Strategy<Value = (Params, usize, Vec<Input>, Vec<Vec<f64>>)> {
    let origin = prop_oneof![
        Just(0.0),
        -1e7f64..1e7,
        Just(topomap_mapper::MAX_COORDINATE),
        Just(-topomap_mapper::MAX_COORDINATE),
        -1e9f64..1e9,
    ];
    let lambda = prop_oneof![
        Just(topomap_mapper::MIN_LAMBDA),
        (-6.0f64..1.0).prop_map(|e| 10f64.powf(e)),
    ];
    (origin, lambda, 2usize..=3).prop_flat_map(|(origin, lambda, dims)| {
        let offset = move |k: i32| {
            (origin + f64::from(k) * lambda / 4.0).clamp(
                -topomap_mapper::MAX_COORDINATE,
                topomap_mapper::MAX_COORDINATE,
            )
        };
        let position = move || prop::collection::vec((-12i32..=12).prop_map(offset), dims);
        let features = prop::collection::vec((-2i8..=2).prop_map(f32::from), M);
        (
            Just(Params {
                lambda,
                ..Params::default()
            }),
            Just(dims),
            prop::collection::vec((position(), features), 1..80),
            prop::collection::vec(position(), 1..20),
        )
    })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    /// The grid's lookups equal a scan of every node, far from the origin and at the smallest λ too.
    #[test]
    fn grid_lookups_equal_a_scan_far_away_and_at_tiny_lambda(
        (p, dims, inputs, queries) in arb_far_case()
    ) {
        let map = run(p, dims, &inputs);
        let inputs = inputs.iter().map(|(s, _)| s);
        for s in inputs.chain(&queries) {
            let d: Vec<f64> = (0..map.len()).map(|j| dist(map.node(j).position, s)).collect();
            let within: Vec<(usize, f64)> =
                (0..d.len()).filter(|&j| d[j] <= p.lambda).map(|j| (j, d[j])).collect();
            prop_assert_eq!(map.nodes_within_lambda(s), within);
            // The nearest node, ties to the lower index.
            let nearest = (0..d.len()).fold(None, |best: Option<(usize, f64)>, j| match best {
                Some((_, bd)) if bd <= d[j] => best,
                _ => Some((j, d[j])),
            });
            prop_assert_eq!(map.nearest(s), nearest);
        }
    }
}
