//! Hand-computed cases for Eqs. (1)–(6), parameter validation and map-part validation.

use approx::assert_relative_eq;
use topomap_mapper::{Error, Map, MapParts, Params, Step};

/// The arithmetic below uses binary fractions, so f32 should be exact; the epsilon only guards
/// against a reordered evaluation.
const EXACT: f32 = 1e-6;

/// α = β = 1/2 keep every product a binary fraction.
fn params() -> Params {
    Params {
        lambda: 0.9,
        alpha: 0.5,
        tau: 1.0,
        gamma: 0.25,
        beta: 0.5,
        persistence: true,
        habituation: true,
    }
}

fn assert_slice_eq(got: &[f32], want: &[f32]) {
    assert_eq!(got.len(), want.len());
    for (g, w) in got.iter().zip(want) {
        assert_relative_eq!(g, w, epsilon = EXACT);
    }
}

/// A map with fresh nodes (δ = 0, u = none) at the given 2-D positions, c = 0, no edges.
fn map_at(params: Params, positions: &[[f64; 2]], m: usize) -> Map {
    Map::from_parts(MapParts {
        params,
        position_dims: 2,
        feature_dims: m,
        positions: positions.iter().flatten().copied().collect(),
        c: vec![0.0; positions.len() * m],
        delta: vec![0.0; positions.len() * m],
        last: vec![None; positions.len()],
        edges: vec![],
        last_visited: None,
        steps: 0,
    })
    .unwrap()
}

#[test]
fn eq1_2_winner_is_nearest_and_ties_go_to_lower_index() {
    let p = Params {
        lambda: 1.5,
        ..params()
    };
    // d_0 = 1.2, d_1 = 0.8: node 1 wins, both are within λ = 1.5 and consolidate.
    let mut map = map_at(p, &[[0.0, 0.0], [2.0, 0.0]], 1);
    let step = map.step(&[1.2, 0.0], &[1.0]).unwrap();
    assert_eq!(
        step,
        Step {
            winner: 1,
            inserted: false,
            consolidated: vec![0, 1]
        }
    );
    // d_0 = d_1 = 1: a tie, the lower index wins.
    let mut map = map_at(p, &[[0.0, 0.0], [2.0, 0.0]], 1);
    assert_eq!(map.step(&[1.0, 0.0], &[1.0]).unwrap().winner, 0);
    assert_eq!(map.nearest(&[1.0, 0.0]), Some((0, 1.0)));
    // Far from both: the nearest is found by the exact fallback, d_1 = √(8² + 6²) = 10.
    assert_eq!(map.nearest(&[10.0, 6.0]), Some((1, 10.0)));
}

#[test]
fn eq3_insertion_with_persistence() {
    let mut map = Map::new(params(), 2, 2).unwrap();
    // First node: no last visited node, c_0 = v.
    let step = map.step(&[0.0, 0.0], &[1.0, 2.0]).unwrap();
    assert_eq!(
        step,
        Step {
            winner: 0,
            inserted: true,
            consolidated: vec![]
        }
    );
    assert_slice_eq(map.node(0).c, &[1.0, 2.0]);
    // 5 m away (> λ): c_1 = γ c_0 + (1 − γ) v = 0.25 [1, 2] + 0.75 [3, −2]
    //                     = [0.25 + 2.25, 0.5 − 1.5] = [2.5, −1.0].
    let step = map.step(&[5.0, 0.0], &[3.0, -2.0]).unwrap();
    assert!(step.inserted);
    assert_eq!(step.winner, 1);
    let node = map.node(1);
    assert_slice_eq(node.c, &[2.5, -1.0]);
    assert_slice_eq(node.delta, &[0.0, 0.0]);
    assert_eq!(node.last, None);
    assert_eq!(node.position, &[5.0, 0.0]);
    assert_eq!(map.edges().collect::<Vec<_>>(), vec![(0, 1)]);
    assert_eq!(map.last_visited(), Some(1));
    assert_eq!(map.steps(), 2);
}

#[test]
fn eq3_insertion_without_persistence_copies_v() {
    let p = Params {
        persistence: false,
        ..params()
    };
    let mut map = Map::new(p, 2, 2).unwrap();
    map.step(&[0.0, 0.0], &[1.0, 2.0]).unwrap();
    map.step(&[5.0, 0.0], &[3.0, -2.0]).unwrap();
    // PM−VP: c_1 = v, but the edge 0–1 is still made.
    assert_slice_eq(map.node(1).c, &[3.0, -2.0]);
    assert_eq!(map.edges().collect::<Vec<_>>(), vec![(0, 1)]);
}

#[test]
fn eq4_6_consolidation_uses_c_before_the_update() {
    let mut map = Map::new(params(), 2, 2).unwrap();
    map.step(&[0.0, 0.0], &[1.0, 2.0]).unwrap();
    // v = [3, −2], c(k) = [1, 2]: v − c(k) = [2, −4].
    // Eq. (4): c = [1, 2] + 0.5 [2, −4] = [2, 0].
    // Eq. (6): δ = 0 + 0.5·0.5 (|[2, −4]| − 0) = [0.5, 1.0].
    let step = map.step(&[0.5, 0.0], &[3.0, -2.0]).unwrap();
    assert_eq!(
        step,
        Step {
            winner: 0,
            inserted: false,
            consolidated: vec![0]
        }
    );
    assert_slice_eq(map.node(0).c, &[2.0, 0.0]);
    assert_slice_eq(map.node(0).delta, &[0.5, 1.0]);
    assert_slice_eq(map.node(0).last.unwrap(), &[3.0, -2.0]);
    // v = [2, 2]: Eq. (5) D = (2 − 3)² + (2 + 2)² = 17 ≥ τ = 1, so it updates.
    // v − c(k) = [0, 2]; Eq. (4): c = [2, 0] + 0.5 [0, 2] = [2, 1];
    // Eq. (6): δ = [0.5 + 0.25 (0 − 0.5), 1 + 0.25 (2 − 1)] = [0.375, 1.25].
    map.step(&[0.0, 0.5], &[2.0, 2.0]).unwrap();
    assert_slice_eq(map.node(0).c, &[2.0, 1.0]);
    assert_slice_eq(map.node(0).delta, &[0.375, 1.25]);
    assert_slice_eq(map.node(0).last.unwrap(), &[2.0, 2.0]);
    // Neither consolidation step adds an edge: the winner stayed node 0.
    assert_eq!(map.edge_count(), 0);
}

#[test]
fn eq5_habituation_blocks_small_changes() {
    let p = Params {
        tau: 20.0,
        ..params()
    };
    let mut map = Map::new(p, 2, 2).unwrap();
    map.step(&[0.0, 0.0], &[1.0, 2.0]).unwrap();
    // u is none: the first consolidation always happens; c = [2, 0], u = [3, −2].
    assert_eq!(
        map.step(&[0.0, 0.0], &[3.0, -2.0]).unwrap().consolidated,
        [0]
    );
    // D = (2 − 3)² + (2 + 2)² = 17 < τ = 20: held back, nothing changes.
    let before = map.to_parts();
    let step = map.step(&[0.0, 0.0], &[2.0, 2.0]).unwrap();
    assert_eq!(step.winner, 0);
    assert!(step.consolidated.is_empty());
    let after = map.to_parts();
    assert_eq!(
        (after.c, after.delta, after.last),
        (before.c, before.delta, before.last)
    );
    // D = (−3 − 3)² + (−2 + 2)² = 36 ≥ 20: consolidates.
    assert_eq!(
        map.step(&[0.0, 0.0], &[-3.0, -2.0]).unwrap().consolidated,
        [0]
    );

    // PM−VH: habituation off ignores τ, even for D = 0.
    let p = Params {
        habituation: false,
        ..p
    };
    let mut map = Map::new(p, 2, 2).unwrap();
    map.step(&[0.0, 0.0], &[1.0, 2.0]).unwrap();
    map.step(&[0.0, 0.0], &[3.0, -2.0]).unwrap();
    assert_eq!(
        map.step(&[0.0, 0.0], &[3.0, -2.0]).unwrap().consolidated,
        [0]
    );
    // c = [2, 0] + 0.5 ([3, −2] − [2, 0]) = [2.5, −1].
    assert_slice_eq(map.node(0).c, &[2.5, -1.0]);
}

#[test]
fn every_node_within_lambda_consolidates() {
    // d_0 = d_1 = 0.5 ≤ λ = 0.9, d_2 = 1.5 > λ.
    let mut map = map_at(params(), &[[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]], 1);
    let step = map.step(&[0.5, 0.0], &[4.0]).unwrap();
    assert_eq!(step.consolidated, [0, 1]);
    // c = 0 + 0.5 (4 − 0) = 2 for both; node 2 untouched.
    assert_slice_eq(map.node(0).c, &[2.0]);
    assert_slice_eq(map.node(1).c, &[2.0]);
    assert_slice_eq(map.node(2).c, &[0.0]);
    assert_eq!(map.node(2).last, None);
}

#[test]
fn transition_edge_joins_previous_and_current_winner() {
    let mut map = Map::new(params(), 2, 1).unwrap();
    map.step(&[0.0, 0.0], &[0.0]).unwrap();
    map.step(&[5.0, 0.0], &[0.0]).unwrap();
    map.step(&[10.0, 0.0], &[0.0]).unwrap();
    // Back at node 0 after node 2: transition edge 0–2; staying at node 0 adds nothing.
    assert_eq!(map.step(&[0.0, 0.1], &[0.0]).unwrap().winner, 0);
    map.step(&[0.1, 0.0], &[0.0]).unwrap();
    assert_eq!(
        map.edges().collect::<Vec<_>>(),
        vec![(0, 1), (0, 2), (1, 2)]
    );
    assert_eq!(map.edge_count(), 3);
    assert_eq!(map.neighbors(0), &[1, 2]);
    // Moving 2 → … → 1 through an existing edge does not duplicate it.
    map.step(&[5.0, 0.0], &[0.0]).unwrap();
    map.step(&[0.0, 0.0], &[0.0]).unwrap();
    assert_eq!(map.edge_count(), 3);
}

#[test]
fn three_dimensional_positions() {
    let mut map = Map::new(params(), 3, 1).unwrap();
    map.step(&[0.0, 0.0, 0.0], &[1.0]).unwrap();
    // ‖(0.5, 0.5, 0.5)‖ = √0.75 ≈ 0.866 ≤ 0.9: consolidates; ‖(0.6, 0.6, 0.6)‖ ≈ 1.04 > 0.9: inserts.
    assert!(!map.step(&[0.5, 0.5, 0.5], &[1.0]).unwrap().inserted);
    assert!(map.step(&[-0.6, 0.6, -0.6], &[1.0]).unwrap().inserted);
    assert_eq!(map.len(), 2);
}

#[test]
fn params_validation_names_parameter_and_value() {
    assert_eq!(Params::default().validate(), Ok(()));
    assert_eq!(Params::default().lambda, 0.9);
    let cases: Vec<(Params, &str, f64)> = vec![
        (
            Params {
                lambda: 0.0,
                ..params()
            },
            "lambda",
            0.0,
        ),
        (
            Params {
                lambda: -1.0,
                ..params()
            },
            "lambda",
            -1.0,
        ),
        (
            Params {
                lambda: f64::INFINITY,
                ..params()
            },
            "lambda",
            f64::INFINITY,
        ),
        (
            Params {
                alpha: 0.0,
                ..params()
            },
            "alpha",
            0.0,
        ),
        (
            Params {
                alpha: 1.0,
                ..params()
            },
            "alpha",
            1.0,
        ),
        (
            Params {
                tau: -0.5,
                ..params()
            },
            "tau",
            -0.5,
        ),
        (
            Params {
                tau: f32::INFINITY,
                ..params()
            },
            "tau",
            f64::INFINITY,
        ),
        (
            Params {
                gamma: -0.25,
                ..params()
            },
            "gamma",
            -0.25,
        ),
        (
            Params {
                gamma: 1.5,
                ..params()
            },
            "gamma",
            1.5,
        ),
        (
            Params {
                beta: 0.0,
                ..params()
            },
            "beta",
            0.0,
        ),
        (
            Params {
                beta: 1.0,
                ..params()
            },
            "beta",
            1.0,
        ),
    ];
    for (p, name, value) in cases {
        let err = p.validate().unwrap_err();
        match &err {
            Error::InvalidParam {
                name: n, value: v, ..
            } => {
                assert_eq!((*n, *v), (name, value));
            }
            other => panic!("expected InvalidParam, got {other:?}"),
        }
        let msg = err.to_string();
        assert!(msg.contains(name), "{msg}");
        assert!(Map::new(p, 2, 1).is_err());
    }
    let nan = Params {
        alpha: f32::NAN,
        ..params()
    }
    .validate()
    .unwrap_err();
    assert!(nan.to_string().contains("alpha = NaN"), "{nan}");
    // The closed ends of τ and γ are allowed.
    assert!(Params {
        tau: 0.0,
        gamma: 0.0,
        ..params()
    }
    .validate()
    .is_ok());
    assert!(Params {
        gamma: 1.0,
        ..params()
    }
    .validate()
    .is_ok());
}

#[test]
fn bad_dimensions_and_inputs_leave_map_unchanged() {
    assert_eq!(
        Map::new(params(), 1, 4).unwrap_err(),
        Error::PositionDims(1)
    );
    assert_eq!(
        Map::new(params(), 4, 4).unwrap_err(),
        Error::PositionDims(4)
    );
    assert_eq!(
        Map::new(params(), 2, 0).unwrap_err(),
        Error::ZeroFeatureDims
    );
    let mut map = Map::new(params(), 2, 2).unwrap();
    map.step(&[0.0, 0.0], &[1.0, 2.0]).unwrap();
    let before = map.to_parts();
    assert_eq!(
        map.step(&[0.0, 0.0, 0.0], &[1.0, 2.0]).unwrap_err(),
        Error::DimensionMismatch {
            what: "input position",
            expected: 2,
            got: 3
        }
    );
    assert_eq!(
        map.step(&[0.0, 0.0], &[1.0]).unwrap_err(),
        Error::DimensionMismatch {
            what: "input features",
            expected: 2,
            got: 1
        }
    );
    let err = map.step(&[0.0, f64::NAN], &[1.0, 2.0]).unwrap_err();
    assert!(
        matches!(
            err,
            Error::NonFinite {
                what: "input position",
                index: 1,
                ..
            }
        ),
        "{err:?}"
    );
    let err = map.step(&[0.0, 0.0], &[f32::INFINITY, 2.0]).unwrap_err();
    assert!(
        matches!(
            err,
            Error::NonFinite {
                what: "input features",
                index: 0,
                ..
            }
        ),
        "{err:?}"
    );
    assert_eq!(map.to_parts(), before);
}

fn good_parts() -> MapParts {
    let mut map = Map::new(params(), 2, 2).unwrap();
    map.step(&[0.0, 0.0], &[1.0, 2.0]).unwrap();
    map.step(&[5.0, 0.0], &[3.0, -2.0]).unwrap();
    map.step(&[5.0, 0.5], &[3.0, -2.0]).unwrap();
    map.to_parts()
}

#[test]
fn from_parts_round_trips() {
    let parts = good_parts();
    assert_eq!(parts.last[0], None);
    assert!(parts.last[1].is_some());
    assert_eq!(Map::from_parts(parts.clone()).unwrap().to_parts(), parts);
}

#[test]
fn from_parts_rejects_inconsistent_parts() {
    let check = |edit: &dyn Fn(&mut MapParts), want: &str| {
        let mut parts = good_parts();
        edit(&mut parts);
        let err = Map::from_parts(parts).unwrap_err().to_string();
        assert!(err.contains(want), "{err:?} lacks {want:?}");
    };
    check(
        &|p| p.positions.push(1.0),
        "positions has length 5, expected 6",
    );
    check(
        &|p| p.c.pop().map(drop).unwrap(),
        "c has length 3, expected 4",
    );
    check(&|p| p.delta.push(0.0), "delta has length 5, expected 4");
    check(&|p| p.last.push(None), "last has length 3, expected 2");
    check(
        &|p| p.last[1] = Some(vec![1.0]),
        "last[1] has length 1, expected 2",
    );
    check(
        &|p| p.positions[3] = f64::NAN,
        "positions of node 1, component 1, is NaN",
    );
    check(
        &|p| p.c[2] = f32::INFINITY,
        "c of node 1, component 0, is inf",
    );
    check(
        &|p| p.delta[1] = -0.5,
        "delta of node 0, component 1, is -0.5",
    );
    check(
        &|p| p.last[1] = Some(vec![0.0, f32::NAN]),
        "last of node 1, component 1",
    );
    check(
        &|p| p.edges.push((0, 2)),
        "edge (0, 2) names a node that does not exist",
    );
    check(&|p| p.edges.push((1, 1)), "edge (1, 1) is a self-loop");
    check(
        &|p| p.edges.push((1, 0)),
        "edge (0, 1) appears more than once",
    );
    check(
        &|p| p.last_visited = Some(2),
        "last visited node 2 does not exist",
    );
    check(&|p| p.position_dims = 4, "position dimension 4");
    check(&|p| p.params.beta = 2.0, "beta = 2");
}

#[test]
fn a_step_counter_at_its_maximum_refuses_the_step_and_leaves_the_map_unchanged() {
    let mut parts = map_at(Params::default(), &[[0.0, 0.0]], 2).to_parts();
    parts.steps = u64::MAX;
    let mut map = Map::from_parts(parts.clone()).unwrap();
    let err = map.step(&[0.1, 0.0], &[1.0, 1.0]).unwrap_err();
    assert!(err.to_string().contains("most its counter holds"), "{err}");
    assert_eq!(map.to_parts(), parts);
}
