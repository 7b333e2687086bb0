//! Any finite input keeps the map finite: features anywhere in the f32 range, including magnitudes
//! near f32::MAX where |v − c| overflows f32, leave every c and δ finite (saturated at ±f32::MAX), and
//! the localizer's activations finite.

use approx::assert_relative_eq;
use proptest::prelude::*;
use topomap_mapper::localize::{activation, DEFAULT_EPS};
use topomap_mapper::{Localizer, Map, Params};

const M: usize = 4;
/// A few f32 roundings, relative.
const ROUNDING: f32 = 1e-6;

/// Finite f32s of every scale, with half of them within a factor 2 of ±f32::MAX.
fn arb_feature() -> impl Strategy<Value = f32> {
    prop_oneof![
        prop::num::f32::NORMAL | prop::num::f32::SUBNORMAL | prop::num::f32::ZERO,
        (0.5f32..=1.0, any::<bool>()).prop_map(|(k, neg)| if neg { -k } else { k } * f32::MAX),
        Just(f32::MAX),
        Just(-f32::MAX),
    ]
}

/// Inputs in a 2 m box, so that with λ ≥ 0.5 most steps consolidate rather than insert.
fn arb_inputs() -> impl Strategy<Value = Vec<(Vec<f64>, Vec<f32>)>> {
    let position = prop::collection::vec(-1.0f64..1.0, 2);
    let features = prop::collection::vec(arb_feature(), M);
    prop::collection::vec((position, features), 1..40)
}

fn arb_params() -> impl Strategy<Value = Params> {
    (
        0.5f64..3.0,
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

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    #[test]
    fn finite_inputs_keep_every_value_and_activation_finite(
        p in arb_params(),
        inputs in arb_inputs(),
        queries in prop::collection::vec(arb_feature(), M * 3),
        slope in 0.01f32..10.0,
    ) {
        let mut map = Map::new(p, 2, M).unwrap();
        let mut localizer = Localizer::new(&map, slope).unwrap();
        for (s, v) in &inputs {
            let step = map.step(s, v).unwrap();
            localizer.refresh(&map, &step.consolidated);
            for j in 0..map.len() {
                let node = map.node(j);
                prop_assert!(node.c.iter().all(|x| x.is_finite()), "c_{} = {:?}", j, node.c);
                prop_assert!(
                    node.delta.iter().all(|x| x.is_finite() && *x >= 0.0),
                    "δ_{} = {:?}", j, node.delta
                );
            }
        }
        // A saved map reloads: from_parts checks the same finiteness.
        prop_assert!(Map::from_parts(map.to_parts()).is_ok());
        let k = map.len().min(3);
        for (x, best) in queries.chunks_exact(M).zip(localizer.top_k(&queries, k).unwrap()) {
            prop_assert_eq!(best.len(), k);
            for (j, ac) in best {
                prop_assert!(ac.is_finite() && ac >= 0.0, "activation of node {} is {}", j, ac);
                let direct = activation(x, map.node(j).c, localizer.relevance_of(j), DEFAULT_EPS);
                prop_assert_eq!(ac.to_bits(), direct.to_bits());
            }
        }
    }
}

#[test]
fn opposite_extremes_saturate_instead_of_overflowing() {
    // α = 0.5, β = 0.5, no habituation, one node at the origin holding c = −f32::MAX. Then v = f32::MAX:
    // v − c = 2·f32::MAX overflows f32; in f64, c + α(v − c) = −MAX + MAX = 0 and
    // δ = 0 + αβ(2·MAX − 0) = 0.5·MAX, both finite.
    let p = Params {
        alpha: 0.5,
        beta: 0.5,
        habituation: false,
        ..Params::default()
    };
    let mut map = Map::new(p, 2, 1).unwrap();
    map.step(&[0.0, 0.0], &[-f32::MAX]).unwrap();
    map.step(&[0.0, 0.0], &[f32::MAX]).unwrap();
    assert_eq!(map.node(0).c, [0.0]);
    assert_eq!(map.node(0).delta, [0.5 * f32::MAX]);
    // Again with v = −MAX: c = 0 + 0.5(−MAX) = −0.5·MAX and δ = 0.5·MAX + 0.25(MAX − 0.5·MAX), all
    // within f32; the f32 path computes them exactly.
    map.step(&[0.0, 0.0], &[-f32::MAX]).unwrap();
    assert_eq!(map.node(0).c, [-0.5 * f32::MAX]);
    assert_eq!(map.node(0).delta, [0.625 * f32::MAX]);
    // c = −0.5·MAX, v = MAX: v − c = 1.5·MAX overflows; c = −0.5·MAX + 0.75·MAX = 0.25·MAX and
    // δ = 0.625·MAX + 0.25(1.5·MAX − 0.625·MAX) = 0.84375·MAX (up to the rounding of 0.625·MAX).
    map.step(&[0.0, 0.0], &[f32::MAX]).unwrap();
    assert_eq!(map.node(0).c, [0.25 * f32::MAX]);
    assert_relative_eq!(
        map.node(0).delta[0],
        0.843_75 * f32::MAX,
        max_relative = ROUNDING
    );
}
