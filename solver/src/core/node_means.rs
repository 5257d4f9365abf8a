//! Weighted means of element values at the nodes, summed in parallel: the
//! shared half of the strain smoothing ([`crate::core::strain`]) and the
//! force-pressure smoothing ([`crate::core::force_pressure`]).
//!
//! Each thread scatters a block of elements into its own node buffer, so no
//! two threads write to the same place; the buffers are then summed node by
//! node. A buffer is kept zero outside the span of nodes it was last written
//! at, so clearing and summing visit only the nodes of the active elements.

use rayon::prelude::*;

use crate::core::fields::{zero_outside, Span, PAR_MIN};

/// Node-sized scratch for the means: the means themselves and one scatter
/// buffer per thread of the pool the scratch was sized in.
#[derive(Debug, Clone, Default)]
pub struct NodeMeans {
    mean: Vec<f64>,
    /// Nodes of `mean` written last time.
    summed: Span,
    threads: Vec<NodeSums>,
}

/// One thread's `[Σ w x, Σ w]` per node, side by side so that an element
/// adds to one place per node.
#[derive(Debug, Clone)]
pub struct NodeSums {
    sums: Vec<[f64; 2]>,
    /// Nodes written last time (zero outside).
    nodes: Span,
}

impl NodeSums {
    /// The per-node `[Σ w x, Σ w]`, zero where nothing was added.
    #[inline]
    pub fn sums_mut(&mut self) -> &mut [[f64; 2]] {
        &mut self.sums
    }
}

impl NodeMeans {
    /// Scratch for `nodes` nodes, one buffer per thread of the current pool.
    pub fn new(nodes: usize) -> Self {
        let mut m = NodeMeans::default();
        m.size_for(nodes);
        m
    }

    /// Sizes an empty scratch for `nodes` nodes (a no-op once sized), so that
    /// an optional stage allocates only when it first runs.
    pub fn size_for(&mut self, nodes: usize) {
        if self.threads.is_empty() || self.mean.len() < nodes {
            let threads = rayon::current_num_threads().max(1);
            self.mean = vec![0.0; nodes];
            self.summed = Span::EMPTY;
            self.threads = (0..threads).map(|_| NodeSums { sums: vec![[0.0; 2]; nodes], nodes: Span::EMPTY }).collect();
        }
    }

    /// Whether every buffer covers `nodes` nodes.
    pub fn covers(&self, nodes: usize) -> bool {
        !self.threads.is_empty() && self.mean.len() >= nodes && self.threads.iter().all(|b| b.sums.len() >= nodes)
    }

    /// Runs `scatter(first, block, sums)` over consecutive blocks of
    /// `values`, one per thread, in parallel: `values[i]` belongs to element
    /// slot `lo + i`, `first` is the slot of `block[0]`, and `sums` is the
    /// thread's buffer, cleared, to add `[w x, w]` to. `scatter` returns the
    /// span of nodes it may have written.
    pub fn scatter<T, F>(&mut self, lo: usize, values: &mut [T], scatter: F)
    where
        T: Send,
        F: Fn(usize, &mut [T], &mut NodeSums) -> Span + Sync,
    {
        let n = values.len();
        let size = n.div_ceil(self.threads.len()).max(1);
        // Buffers that get no block (fewer elements than threads) must not keep the last sums.
        for b in self.threads.iter_mut().skip(n.div_ceil(size)) {
            b.sums[b.nodes.range()].fill([0.0; 2]);
            b.nodes = Span::EMPTY;
        }
        values.par_chunks_mut(size).zip(self.threads.par_iter_mut()).enumerate().for_each(|(t, (block, b))| {
            b.sums[b.nodes.range()].fill([0.0; 2]);
            b.nodes = scatter(lo + t * size, block, b);
        });
    }

    /// Sums the threads' buffers and returns, per node, the weighted mean of
    /// what was scattered there (zero where no weight was added).
    pub fn means(&mut self) -> &[f64] {
        let span = self.threads.iter().fold(Span::EMPTY, |s, b| s.union(b.nodes));
        zero_outside(&mut self.mean, self.summed, span, 0.0);
        self.summed = span;
        let r = span.range();
        let lo = r.start;
        let threads = &self.threads;
        assert!(threads.iter().all(|b| b.sums.len() >= r.end));
        self.mean[r].par_iter_mut().enumerate().with_min_len(PAR_MIN).for_each(|(i, m)| {
            // SAFETY: `lo + i` lies in the span, which every buffer covers (asserted above).
            let sum = |b: &NodeSums| unsafe { *b.sums.get_unchecked(lo + i) };
            let [mut a, mut w] = sum(&threads[0]);
            for b in &threads[1..] {
                let [x, y] = sum(b);
                a += x;
                w += y;
            }
            *m = if w > 0.0 { a / w } else { 0.0 };
        });
        &self.mean
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Values scattered from many blocks, on several threads, give the plain
    /// weighted means, and a later round keeps nothing of the earlier ones,
    /// also in a buffer that gets no block (fewer elements than threads).
    #[test]
    fn blocks_on_threads_give_the_plain_means() {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(3).build().unwrap();
        pool.install(|| {
            let nodes = 12;
            // Element e touches nodes e and e + 1 with value x_e, weight w_e.
            let mut m = NodeMeans::new(nodes);
            for (round, lo) in [0, 1, 8].into_iter().enumerate() {
                let elems: Vec<(f64, f64)> =
                    (0..10).map(|e| ((e * (round + 2)) as f64, 1.0 + (e % 3) as f64)).collect();
                let mut values = vec![0.0; elems.len() - lo];
                m.scatter(lo, &mut values, |first, block, b| {
                    let mut span = Span::EMPTY;
                    for (i, v) in block.iter_mut().enumerate() {
                        let e = first + i;
                        let (x, w) = elems[e];
                        *v = x;
                        for n in [e, e + 1] {
                            b.sums_mut()[n][0] += w * x;
                            b.sums_mut()[n][1] += w;
                        }
                        span.cover(e, e + 1);
                    }
                    span
                });
                let plain: Vec<f64> = (0..nodes)
                    .map(|n| {
                        let near = (lo..elems.len()).filter(|&e| e == n || e + 1 == n);
                        let (a, w) = near.fold((0.0, 0.0), |(a, w), e| (a + elems[e].1 * elems[e].0, w + elems[e].1));
                        if w > 0.0 {
                            a / w
                        } else {
                            0.0
                        }
                    })
                    .collect();
                assert_eq!(&m.means()[..nodes], &plain[..], "round {round}");
                assert!(values.iter().zip(lo..).all(|(&v, e)| v == elems[e].0));
            }
        });
    }
}
