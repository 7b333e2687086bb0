//! Uniform grid over node positions: the spatial index behind the winner search.
//!
//! Cells are squares (cubes) of side λ, so the nodes within λ of a point lie in 3 (rarely 4) cells per
//! axis around it: a lookup costs 3^n cell visits whatever the map's size, and wherever the point lies
//! (the window's margin for rounding is relative to λ, not to the coordinates). Cells are grouped in blocks
//! of 8 per axis; a hash map finds a block, and a block is a dense array of per-cell list heads. A
//! robot's consecutive inputs then mostly touch one block, which stays in cache, instead of 3^n
//! scattered hash entries. The nodes of a cell form a linked list through `next`.

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hash, Hasher};

/// Cells per block along each axis.
const BLOCK: i64 = 8;
/// End of a cell's node list.
const NONE: u32 = u32::MAX;

/// Integer block coordinates; the third is 0 for 2-D maps.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Key([i64; 3]);

impl Hash for Key {
    fn hash<H: Hasher>(&self, state: &mut H) {
        // One pre-mixed word: the derived impl would feed the bytes through `Hasher::write`.
        let [a, b, c] = self.0.map(|x| x as u64);
        let mut x = a.wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ b.wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
            ^ c.wrapping_mul(0x1656_67B1_9E37_79F9);
        x ^= x >> 32;
        x = x.wrapping_mul(0xD6E8_FEB8_6659_FD93);
        x ^= x >> 29;
        state.write_u64(x);
    }
}

/// Passes through the word `Key::hash` mixed; SipHash would cost as much as the rest of a lookup.
#[derive(Default)]
struct PassThrough(u64);

impl Hasher for PassThrough {
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = (self.0.rotate_left(8) ^ u64::from(b)).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        }
    }
    fn write_u64(&mut self, x: u64) {
        self.0 = x;
    }
    fn finish(&self) -> u64 {
        self.0
    }
}

/// The grid.
#[derive(Debug, Clone)]
pub(crate) struct Grid {
    side: f64,
    dims: usize,
    /// Block key → block number.
    blocks: HashMap<Key, usize, BuildHasherDefault<PassThrough>>,
    /// Per block, BLOCK^dims list heads (first node of each cell), cell-major within the block.
    heads: Vec<u32>,
    /// Per node, the next node of its cell.
    next: Vec<u32>,
}

impl Grid {
    /// An empty grid of cells of `side` (λ) over `dims` (2 or 3) coordinates.
    pub(crate) fn new(side: f64, dims: usize) -> Grid {
        Grid {
            side,
            dims,
            blocks: HashMap::default(),
            heads: Vec::new(),
            next: Vec::new(),
        }
    }

    fn block_len(&self) -> usize {
        (BLOCK as usize).pow(self.dims as u32)
    }

    fn coord(&self, x: f64) -> i64 {
        // `as` saturates, so even absurdly far positions get a cell, and stays monotone in x.
        (x / self.side).floor() as i64
    }

    /// The block key of a cell and the cell's offset within its block.
    fn locate(&self, cell: &[i64; 3]) -> (Key, usize) {
        let mut key = [0; 3];
        let mut offset = 0;
        for i in 0..self.dims {
            key[i] = cell[i].div_euclid(BLOCK);
            offset = offset * BLOCK as usize + cell[i].rem_euclid(BLOCK) as usize;
        }
        (Key(key), offset)
    }

    /// Files node `j`, the next node in index order, at position `p`.
    pub(crate) fn insert(&mut self, j: usize, p: &[f64]) {
        assert_eq!(j, self.next.len(), "nodes are filed in index order");
        let j = u32::try_from(j)
            .ok()
            .filter(|&j| j != NONE)
            .expect("at most 2^32 − 1 nodes");
        let mut cell = [0; 3];
        for (k, &x) in cell.iter_mut().zip(p) {
            *k = self.coord(x);
        }
        let (key, offset) = self.locate(&cell);
        let block_len = self.block_len();
        let next_block = self.blocks.len();
        let block = *self.blocks.entry(key).or_insert(next_block);
        if block == next_block {
            self.heads.resize(self.heads.len() + block_len, NONE);
        }
        let head = &mut self.heads[block * block_len + offset];
        self.next.push(*head);
        *head = j;
    }

    /// Calls `f` with every node filed in a cell that may hold points within `r` of `s`; every node whose
    /// computed Euclidean distance to `s` is ≤ `r` is among them (others may be too). A lookup visits the
    /// cells of a window of about `2r` per axis, or, when that window holds more cells than the grid holds
    /// nodes (a map of a few nodes, or, beyond the mapper's range, an `s / r` too large for cell numbers to be
    /// exact), offers every node instead: its cost is the lesser of the two whatever `s` and `r` are.
    pub(crate) fn for_each_near(&self, s: &[f64], r: f64, mut f: impl FnMut(usize)) {
        // A node whose computed distance is ≤ r lies within r (1 + 5ε) of s along every axis: the
        // difference, its square, the sum of non-negative squares and the square root each round by at most
        // ε relative (no square underflows while r is above 1e-150, see `Params::validate`). So the margin
        // is relative to r alone, and the window spans 3 or 4 cells per axis wherever s lies. The window's
        // ends are rounded, but rounding and `coord` are monotone, so every node within the true window
        // falls in a cell of the computed one.
        let reach = r + r * 1e-9;
        let mut lo = [0i64; 3];
        let mut hi = [0i64; 3];
        let mut cells = 1u128;
        for i in 0..self.dims {
            lo[i] = self.coord(s[i] - reach);
            hi[i] = self.coord(s[i] + reach);
            cells = cells.saturating_mul((i128::from(hi[i]) - i128::from(lo[i]) + 1) as u128);
        }
        if cells > self.next.len() as u128 {
            (0..self.next.len()).for_each(f);
            return;
        }
        let block_len = self.block_len();
        let mut cached: Option<(Key, Option<usize>)> = None;
        let mut cell = lo;
        loop {
            let (key, offset) = self.locate(&cell);
            let block = match cached {
                Some((k, b)) if k == key => b,
                _ => {
                    let b = self.blocks.get(&key).copied();
                    cached = Some((key, b));
                    b
                }
            };
            if let Some(b) = block {
                let mut j = self.heads[b * block_len + offset];
                while j != NONE {
                    f(j as usize);
                    j = self.next[j as usize];
                }
            }
            // Odometer over the window, last axis fastest.
            let mut axis = self.dims;
            loop {
                if axis == 0 {
                    return;
                }
                axis -= 1;
                if cell[axis] < hi[axis] {
                    cell[axis] += 1;
                    break;
                }
                cell[axis] = lo[axis];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn distance(a: &[f64], b: &[f64]) -> f64 {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y) * (x - y))
            .sum::<f64>()
            .sqrt()
    }

    proptest! {
        /// Beyond the mapper's range too (the grid is not what refuses such positions): every node whose
        /// distance is ≤ r is offered, and a lookup at 1e300 or with r = 1e-100 returns at once instead of
        /// walking a window of 10^30 cells.
        #[test]
        fn every_node_within_r_is_offered_at_any_position_and_radius(
            centre in prop_oneof![Just(0.0), -1e300f64..1e300, -1e15f64..1e15],
            r in (-100.0f64..300.0).prop_map(|e| 10f64.powf(e)),
            offsets in prop::collection::vec(prop::collection::vec(-8i32..=8, 2), 1..40),
        ) {
            let mut grid = Grid::new(r, 2);
            let positions: Vec<[f64; 2]> = offsets
                .iter()
                .map(|o| [centre + f64::from(o[0]) * r / 4.0, centre + f64::from(o[1]) * r / 4.0])
                .collect();
            for (j, p) in positions.iter().enumerate() {
                grid.insert(j, p);
            }
            for s in &positions {
                let mut offered = Vec::new();
                grid.for_each_near(s, r, |j| offered.push(j));
                for (j, p) in positions.iter().enumerate() {
                    if distance(p, s) <= r {
                        prop_assert!(offered.contains(&j), "node {j} at {p:?} missed from {s:?}");
                    }
                }
            }
        }
    }
}
