//! The topological map and one mapping step: Eqs. (1)–(6) of Sousa & Bassani.
//!
//! Node j holds its position p_j (n = 2 or 3 coordinates), the consolidated features c_j and the
//! average feature distance δ_j (m components each), and u_j, the last vector it consolidated (none at
//! first). Edges are undirected and unique. One step with input position s and features v:
//!
//! ```text
//! (1)  d_j = ‖s − p_j‖                                     Euclidean distance to every node
//! (2)  w   = argmin_j d_j                                  winner (ties: lower index)
//!
//! if the map is empty or d_w > λ: insert node η with p_η = s, δ_η = 0, u_η = none,
//! (3)  c_η = γ c_l + (1 − γ) v                             l = last visited node (c_η = v if none,
//!                                                          or if persistence is off)
//!      and an edge l–η.
//!
//! otherwise every node j with d_j ≤ λ (the winner and any others):
//! (5)  D = Σ_i (v_i − u_ji)²                               habituation: update only if u_j is none
//!                                                          or D ≥ τ (always if habituation is off)
//! (4)  c_j(k+1) = c_j(k) + α (v − c_j(k))                  consolidation of the visual features
//! (6)  δ_j(k+1) = δ_j(k) + α β (|v − c_j(k)| − δ_j(k))     average feature distance, with c_j(k)
//!                                                          the value before this step's Eq. (4)
//!      u_j = v
//!      and a transition edge previous winner – w when they differ.
//! ```
//!
//! The winner search uses a uniform grid of cell side λ (see `grid.rs`), so a step costs the same
//! whatever the map's size.
//!
//! Every stored value stays finite for any finite input. Eqs. (3), (4) and (6) are computed in f32,
//! which overflows only for features near f32::MAX (|v − c| can reach 2 · f32::MAX ≈ 6.8e38; below
//! f32::MAX / 4 ≈ 8.5e37 in every |v_i| and |c_ji| it cannot). A component whose f32 result is not
//! finite is recomputed in f64, where these sums cannot overflow, and saturated to ±f32::MAX, the
//! nearest finite value; every other component keeps its f32 result bit for bit. An overflowing D in Eq. (5) is +∞, which is ≥ τ as the true D is, so habituation
//! still decides correctly.

use crate::grid::Grid;
use crate::{Error, Params};

/// The topological map: nodes are indices `0..len()`, their vectors stored node-major in flat arrays.
#[derive(Debug, Clone)]
pub struct Map {
    params: Params,
    n: usize,
    m: usize,
    positions: Vec<f64>,
    c: Vec<f32>,
    delta: Vec<f32>,
    /// u_j where `has_last[j]`, zeros elsewhere.
    last: Vec<f32>,
    has_last: Vec<bool>,
    /// Sorted neighbour lists; each edge appears in both of its nodes' lists.
    adjacency: Vec<Vec<usize>>,
    edge_count: usize,
    last_visited: Option<usize>,
    steps: u64,
    grid: Grid,
    /// Scratch list of (node, distance) within λ, kept to avoid an allocation per step.
    near: Vec<(usize, f64)>,
    /// Whether some input or loaded c held a component beyond [`NO_OVERFLOW`]; from then on Eqs. (4) and
    /// (6) check for overflow. Until then every c_j component lies within it (c_j is a blend of inputs),
    /// so the plain f32 loop cannot overflow. Both loops give the same values wherever f32 does not
    /// overflow, so the flag changes only the speed, never a result.
    wide: bool,
}

/// What one step did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Step {
    /// The winner of Eq. (2), or the inserted node η.
    pub winner: usize,
    /// Whether the step inserted a node (then `winner` is the new node).
    pub inserted: bool,
    /// The nodes that consolidated the input (Eqs. (4), (6)), ascending; nodes within λ that
    /// habituation held back are not listed. Empty when a node was inserted.
    pub consolidated: Vec<usize>,
}

/// A borrowed view of one node.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NodeRef<'a> {
    /// p_j.
    pub position: &'a [f64],
    /// c_j, the consolidated features.
    pub c: &'a [f32],
    /// δ_j, the average feature distance.
    pub delta: &'a [f32],
    /// u_j, the last vector the node consolidated; `None` until it consolidates one.
    pub last: Option<&'a [f32]>,
}

/// The whole state of a map as plain data, for map files: [`Map::to_parts`] and [`Map::from_parts`].
#[derive(Debug, Clone, PartialEq)]
pub struct MapParts {
    /// The parameters.
    pub params: Params,
    /// n, 2 or 3.
    pub position_dims: usize,
    /// m.
    pub feature_dims: usize,
    /// Node positions, node-major: `nodes × position_dims`. Its length fixes the node count.
    pub positions: Vec<f64>,
    /// c, node-major: `nodes × feature_dims`.
    pub c: Vec<f32>,
    /// δ, node-major: `nodes × feature_dims`.
    pub delta: Vec<f32>,
    /// u per node (`None` until the node consolidates).
    pub last: Vec<Option<Vec<f32>>>,
    /// Each undirected edge once, as (lo, hi), ascending.
    pub edges: Vec<(usize, usize)>,
    /// The last visited node.
    pub last_visited: Option<usize>,
    /// Steps taken so far.
    pub steps: u64,
}

impl Map {
    /// An empty map. `position_dims` must be 2 or 3, `feature_dims` at least 1, the parameters valid.
    pub fn new(params: Params, position_dims: usize, feature_dims: usize) -> Result<Map, Error> {
        params.validate()?;
        if !(2..=3).contains(&position_dims) {
            return Err(Error::PositionDims(position_dims));
        }
        if feature_dims == 0 {
            return Err(Error::ZeroFeatureDims);
        }
        Ok(Map {
            params,
            n: position_dims,
            m: feature_dims,
            positions: Vec::new(),
            c: Vec::new(),
            delta: Vec::new(),
            last: Vec::new(),
            has_last: Vec::new(),
            adjacency: Vec::new(),
            edge_count: 0,
            last_visited: None,
            steps: 0,
            grid: Grid::new(params.lambda, position_dims),
            near: Vec::new(),
            wide: false,
        })
    }

    /// One mapping step with input position `s` (n coordinates) and features `v` (m components):
    /// Eqs. (1)–(6), see the module docs. A wrong length or a non-finite value is an error and leaves
    /// the map unchanged. Any finite input is accepted and keeps c and δ finite: a component whose
    /// Eq. (3), (4) or (6) would overflow f32 (features near ±f32::MAX) saturates at ±f32::MAX. A map whose
    /// step counter is at `u64::MAX` refuses further steps.
    pub fn step(&mut self, s: &[f64], v: &[f32]) -> Result<Step, Error> {
        check_input("input position", s, self.n)?;
        check_position(s)?;
        check_input("input features", v, self.m)?;
        self.steps = self
            .steps
            .checked_add(1)
            .ok_or(Error::StepCount(self.steps))?;
        self.wide |= beyond_no_overflow(v);

        let mut near = std::mem::take(&mut self.near);
        self.within_lambda(s, &mut near);
        // Eq. (2): the candidates come sorted by index, so keeping only strictly closer nodes breaks
        // ties towards the lower index.
        let winner = near
            .iter()
            .fold(None, |best: Option<(usize, f64)>, &(j, d)| match best {
                Some((_, bd)) if bd <= d => best,
                _ => Some((j, d)),
            });
        let step = match winner {
            None => Step {
                winner: self.insert(s, v),
                inserted: true,
                consolidated: Vec::new(),
            },
            Some((w, _)) => {
                let consolidated = near
                    .iter()
                    .filter_map(|&(j, _)| self.consolidate(j, v).then_some(j))
                    .collect();
                if let Some(l) = self.last_visited {
                    if l != w {
                        self.add_edge(l, w);
                    }
                }
                self.last_visited = Some(w);
                Step {
                    winner: w,
                    inserted: false,
                    consolidated,
                }
            }
        };
        self.near = near;
        Ok(step)
    }

    /// Eq. (1) for the nodes the grid offers: fills `near` with (j, d_j) for every node with d_j ≤ λ,
    /// ascending by j.
    fn within_lambda(&self, s: &[f64], near: &mut Vec<(usize, f64)>) {
        near.clear();
        let lambda = self.params.lambda;
        self.grid.for_each_near(s, lambda, |j| {
            let d = distance(self.position(j), s);
            if d <= lambda {
                near.push((j, d));
            }
        });
        near.sort_unstable_by_key(|&(j, _)| j);
    }

    /// Inserts node η at `s` with Eq. (3) and the edge from the last visited node; returns η.
    fn insert(&mut self, s: &[f64], v: &[f32]) -> usize {
        let eta = self.len();
        let m = self.m;
        self.positions.extend_from_slice(s);
        match self.last_visited {
            // Eq. (3): persistence carries part of the previous place's view into the new node.
            Some(l) if self.params.persistence => {
                let g = self.params.gamma;
                self.c.reserve(m);
                for (i, &x) in v.iter().enumerate() {
                    let cl = self.c[l * m + i];
                    let c = g * cl + (1.0 - g) * x;
                    self.c.push(if c.is_finite() {
                        c
                    } else {
                        // Rounding can push a blend of two values near f32::MAX past it.
                        saturate(f64::from(g) * f64::from(cl) + f64::from(1.0 - g) * f64::from(x))
                    });
                }
            }
            _ => self.c.extend_from_slice(v),
        }
        self.delta.resize(self.delta.len() + m, 0.0);
        self.last.resize(self.last.len() + m, 0.0);
        self.has_last.push(false);
        self.adjacency.push(Vec::new());
        self.grid.insert(eta, s);
        if let Some(l) = self.last_visited {
            self.add_edge(l, eta);
        }
        self.last_visited = Some(eta);
        eta
    }

    /// Eqs. (5), (4), (6) for node `j`; returns whether it consolidated (habituation may hold it back).
    fn consolidate(&mut self, j: usize, v: &[f32]) -> bool {
        let Params {
            alpha,
            beta,
            tau,
            habituation,
            ..
        } = self.params;
        let range = j * self.m..(j + 1) * self.m;
        let u = &mut self.last[range.clone()];
        // Eq. (5): habituation.
        if habituation && self.has_last[j] && squared_distance(v, u) < tau {
            return false;
        }
        let rate = alpha * beta;
        let c = &mut self.c[range.clone()];
        let delta = &mut self.delta[range];
        if self.wide {
            for (((c, d), u), &x) in c.iter_mut().zip(delta).zip(u).zip(v) {
                let diff = x - *c;
                let next_c = *c + alpha * diff;
                let next_d = *d + rate * (diff.abs() - *d);
                (*c, *d) = if next_c.is_finite() && next_d.is_finite() {
                    (next_c, next_d)
                } else {
                    consolidate_wide(*c, *d, x, alpha, rate)
                };
                *u = x;
            }
        } else {
            for (((c, d), u), &x) in c.iter_mut().zip(delta).zip(u).zip(v) {
                let diff = x - *c; // v − c_j(k), before Eq. (4) moves c_j
                *c += alpha * diff; // Eq. (4)
                *d += rate * (diff.abs() - *d); // Eq. (6)
                *u = x;
            }
        }
        self.has_last[j] = true;
        true
    }

    fn add_edge(&mut self, a: usize, b: usize) {
        if let Err(at) = self.adjacency[a].binary_search(&b) {
            self.adjacency[a].insert(at, b);
            let at = self.adjacency[b].binary_search(&a).unwrap_err();
            self.adjacency[b].insert(at, a);
            self.edge_count += 1;
        }
    }

    /// The parameters.
    pub fn params(&self) -> &Params {
        &self.params
    }

    /// Every node's position p_j, node-major: `len() × position_dims()`.
    pub fn positions(&self) -> &[f64] {
        &self.positions
    }

    /// Every node's consolidated features c_j, node-major: `len() × feature_dims()`.
    pub fn c(&self) -> &[f32] {
        &self.c
    }

    /// Every node's average feature distance δ_j, node-major: `len() × feature_dims()`.
    pub fn delta(&self) -> &[f32] {
        &self.delta
    }

    /// n, the number of position coordinates (2 or 3).
    pub fn position_dims(&self) -> usize {
        self.n
    }

    /// m, the number of feature components.
    pub fn feature_dims(&self) -> usize {
        self.m
    }

    /// The number of nodes.
    pub fn len(&self) -> usize {
        self.has_last.len()
    }

    /// Whether the map has no node.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn position(&self, j: usize) -> &[f64] {
        &self.positions[j * self.n..(j + 1) * self.n]
    }

    /// Node `j`. Panics if `j >= len()`.
    pub fn node(&self, j: usize) -> NodeRef<'_> {
        let range = j * self.m..(j + 1) * self.m;
        NodeRef {
            position: self.position(j),
            c: &self.c[range.clone()],
            delta: &self.delta[range.clone()],
            last: self.has_last[j].then(|| &self.last[range]),
        }
    }

    /// The neighbours of node `j`, ascending. Panics if `j >= len()`.
    pub fn neighbors(&self, j: usize) -> &[usize] {
        &self.adjacency[j]
    }

    /// Each undirected edge once as (lo, hi), in ascending order.
    pub fn edges(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
        self.adjacency
            .iter()
            .enumerate()
            .flat_map(|(j, adj)| adj.iter().filter(move |&&k| k > j).map(move |&k| (j, k)))
    }

    /// The number of edges.
    pub fn edge_count(&self) -> usize {
        self.edge_count
    }

    /// The last visited node: the previous step's winner or inserted node.
    pub fn last_visited(&self) -> Option<usize> {
        self.last_visited
    }

    /// The number of steps taken since the map was created (across saves and loads).
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// The node nearest to `s` and its distance, whatever the distance (ties: lower index); `None` for
    /// an empty map. Within λ this uses the grid; only farther queries scan every node.
    /// Panics if `s.len() != position_dims()`.
    pub fn nearest(&self, s: &[f64]) -> Option<(usize, f64)> {
        assert_eq!(s.len(), self.n, "nearest: position has the wrong dimension");
        let mut near = Vec::new();
        self.within_lambda(s, &mut near);
        // Any node outside the grid window is farther than λ, so it cannot beat a node within λ.
        let candidates = if near.is_empty() {
            (0..self.len())
                .map(|j| (j, distance(self.position(j), s)))
                .collect()
        } else {
            near
        };
        candidates
            .into_iter()
            .fold(None, |best, (j, d)| match best {
                Some((_, bd)) if bd <= d => best,
                _ => Some((j, d)),
            })
    }

    /// Every node within λ of `s` with its distance, ascending by index: the nodes an input at `s` would
    /// consolidate into, and the ground truth of localizing an image taken at `s`.
    /// Panics if `s.len() != position_dims()`.
    pub fn nodes_within_lambda(&self, s: &[f64]) -> Vec<(usize, f64)> {
        assert_eq!(
            s.len(),
            self.n,
            "nodes_within_lambda: position has the wrong dimension"
        );
        let mut near = Vec::new();
        self.within_lambda(s, &mut near);
        near
    }

    /// The whole state as plain data.
    pub fn to_parts(&self) -> MapParts {
        MapParts {
            params: self.params,
            position_dims: self.n,
            feature_dims: self.m,
            positions: self.positions.clone(),
            c: self.c.clone(),
            delta: self.delta.clone(),
            last: (0..self.len())
                .map(|j| self.node(j).last.map(<[f32]>::to_vec))
                .collect(),
            edges: self.edges().collect(),
            last_visited: self.last_visited,
            steps: self.steps,
        }
    }

    /// Rebuilds a map from saved parts, checking everything: parameters, dimensions, array lengths,
    /// finite values, δ ≥ 0, edge indices (no self-loops, no duplicates in either orientation) and the
    /// last visited node. Continuing the rebuilt map gives exactly what continuing the original gives.
    pub fn from_parts(parts: MapParts) -> Result<Map, Error> {
        let MapParts {
            params,
            position_dims: n,
            feature_dims: m,
            positions,
            c,
            delta,
            last,
            edges,
            last_visited,
            steps,
        } = parts;
        let mut map = Map::new(params, n, m)?;
        if positions.len() % n != 0 {
            return Err(Error::PartsLength {
                field: "positions".into(),
                expected: positions.len().next_multiple_of(n),
                got: positions.len(),
            });
        }
        let nodes = positions.len() / n;
        for (field, len, expected) in [
            ("c", c.len(), nodes * m),
            ("delta", delta.len(), nodes * m),
            ("last", last.len(), nodes),
        ] {
            if len != expected {
                return Err(Error::PartsLength {
                    field: field.into(),
                    expected,
                    got: len,
                });
            }
        }
        check_parts_values("positions", &positions, n, |x| {
            (!crate::params::is_supported_coordinate(x)).then_some(crate::params::COORDINATE_RANGE)
        })?;
        check_parts_values("c", &c, m, |_| None)?;
        check_parts_values("delta", &delta, m, |x| {
            (x < 0.0).then_some("δ is an average of absolute values, never negative")
        })?;
        let mut flat_last = vec![0.0; nodes * m];
        let mut has_last = vec![false; nodes];
        for (j, u) in last.iter().enumerate() {
            if let Some(u) = u {
                if u.len() != m {
                    return Err(Error::PartsLength {
                        field: format!("last[{j}]"),
                        expected: m,
                        got: u.len(),
                    });
                }
                if let Some(i) = u.iter().position(|x| !x.is_finite()) {
                    return Err(Error::PartsValue {
                        field: "last",
                        node: j,
                        index: i,
                        value: u[i].into(),
                        reason: "not finite",
                    });
                }
                flat_last[j * m..(j + 1) * m].copy_from_slice(u);
                has_last[j] = true;
            }
        }
        let mut adjacency = vec![Vec::new(); nodes];
        for &(a, b) in &edges {
            if a >= nodes || b >= nodes {
                return Err(Error::PartsEdge(a, b, "names a node that does not exist"));
            }
            if a == b {
                return Err(Error::PartsEdge(a, b, "is a self-loop"));
            }
            adjacency[a].push(b);
            adjacency[b].push(a);
        }
        for (j, adj) in adjacency.iter_mut().enumerate() {
            adj.sort_unstable();
            if let Some(w) = adj.windows(2).find(|w| w[0] == w[1]) {
                let (a, b) = (j.min(w[0]), j.max(w[0]));
                return Err(Error::PartsEdge(a, b, "appears more than once"));
            }
        }
        if let Some(l) = last_visited {
            if l >= nodes {
                return Err(Error::PartsLastVisited { node: l, nodes });
            }
        }
        for j in 0..nodes {
            map.grid.insert(j, &positions[j * n..(j + 1) * n]);
        }
        map.positions = positions;
        map.c = c;
        map.delta = delta;
        map.last = flat_last;
        map.has_last = has_last;
        map.adjacency = adjacency;
        map.edge_count = edges.len();
        map.last_visited = last_visited;
        map.steps = steps;
        map.wide = beyond_no_overflow(&map.c);
        Ok(map)
    }
}

/// Every coordinate of `s` (finite already) within the range the mapper supports.
fn check_position(s: &[f64]) -> Result<(), Error> {
    match s
        .iter()
        .position(|&x| !crate::params::is_supported_coordinate(x))
    {
        Some(index) => Err(Error::OutOfRange {
            what: "input position",
            index,
            value: s[index],
        }),
        None => Ok(()),
    }
}

fn check_input<T: Copy + Into<f64>>(
    what: &'static str,
    x: &[T],
    expected: usize,
) -> Result<(), Error> {
    if x.len() != expected {
        return Err(Error::DimensionMismatch {
            what,
            expected,
            got: x.len(),
        });
    }
    match x.iter().position(|&v| !v.into().is_finite()) {
        Some(index) => Err(Error::NonFinite {
            what,
            index,
            value: x[index].into(),
        }),
        None => Ok(()),
    }
}

/// Checks that every value of a node-major array is finite and passes `extra`.
fn check_parts_values<T: Copy + Into<f64>>(
    field: &'static str,
    values: &[T],
    width: usize,
    extra: impl Fn(f64) -> Option<&'static str>,
) -> Result<(), Error> {
    for (k, &x) in values.iter().enumerate() {
        let x: f64 = x.into();
        let reason = if x.is_finite() {
            extra(x)
        } else {
            Some("not finite")
        };
        if let Some(reason) = reason {
            return Err(Error::PartsValue {
                field,
                node: k / width,
                index: k % width,
                value: x,
                reason,
            });
        }
    }
    Ok(())
}

/// While every |v_i| and |c_ji| is at most this, Eqs. (4) and (6) cannot overflow f32: |v − c| ≤ f32::MAX / 2,
/// c_j moves between c_j and v, and δ_j between δ_j (≤ f32::MAX) and |v − c|.
const NO_OVERFLOW: f32 = f32::MAX / 4.0;

/// Whether some |x_i| exceeds [`NO_OVERFLOW`]; branchless, so that it vectorizes.
fn beyond_no_overflow(x: &[f32]) -> bool {
    x.iter().fold(false, |big, x| big | (x.abs() > NO_OVERFLOW))
}

/// Eqs. (4) and (6) for one component in f64, for when f32 overflows: |v − c| ≤ 2 · f32::MAX and the
/// sums stay far below f64::MAX. Returns (c_j(k+1), δ_j(k+1)) saturated to the finite f32 range.
fn consolidate_wide(c: f32, d: f32, x: f32, alpha: f32, rate: f32) -> (f32, f32) {
    let (c, d, x) = (f64::from(c), f64::from(d), f64::from(x));
    let diff = x - c;
    (
        saturate(c + f64::from(alpha) * diff),
        saturate(d + f64::from(rate) * (diff.abs() - d)),
    )
}

/// The f32 nearest to `x` within the finite range: ±f32::MAX beyond it.
fn saturate(x: f64) -> f32 {
    let max = f64::from(f32::MAX);
    x.clamp(-max, max) as f32
}

/// Eq. (1): Euclidean distance between positions.
fn distance(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt()
}

/// Eq. (5): Σ_i (a_i − b_i)², summed in 8 lanes so that it vectorizes (a strict left-to-right f32 sum
/// cannot) and stays deterministic.
pub(crate) fn squared_distance(a: &[f32], b: &[f32]) -> f32 {
    let mut lanes = [0.0f32; 8];
    let mut a8 = a.chunks_exact(8);
    let mut b8 = b.chunks_exact(8);
    for (x, y) in (&mut a8).zip(&mut b8) {
        for k in 0..8 {
            let d = x[k] - y[k];
            lanes[k] += d * d;
        }
    }
    let tail: f32 = a8
        .remainder()
        .iter()
        .zip(b8.remainder())
        .map(|(x, y)| (x - y) * (x - y))
        .sum();
    lanes.iter().sum::<f32>() + tail
}
