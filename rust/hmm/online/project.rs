//! A frame's projections x_i = w_i . y on the rows of the weights (M x n), the largest part
//! of a frame's cost once the smoothing runs on the active states. Each row's sum is
//! computed as eight lanes over the columns (lane k takes columns k, k + 8, ...), added
//! pairwise at the end: one row alone is a chain of dependent additions, so the rows are
//! stored in blocks of eight, column by column, and a block's eight rows advance together,
//! each lane of the block one vector register.

/// Rows per block.
const BLOCK: usize = 8;
/// Lanes per row sum.
const LANES: usize = 8;

/// The weights in blocks of [`BLOCK`] rows (the last padded with zero rows), each block
/// column-major: entry (r, j) of block b at `b * BLOCK * n + j * BLOCK + r`.
#[derive(Debug, Clone)]
pub(super) struct Blocked {
    rows: usize,
    n: usize,
    data: Vec<f64>,
}

impl Blocked {
    /// From `weights` (rows x n, row-major), n > 0.
    pub(super) fn new(weights: &[f64], n: usize) -> Self {
        let rows = weights.len() / n;
        let mut data = vec![0.0; rows.div_ceil(BLOCK) * BLOCK * n];
        for (i, w) in weights.chunks_exact(n).enumerate() {
            let block = &mut data[(i / BLOCK) * BLOCK * n..];
            for (j, &v) in w.iter().enumerate() {
                block[j * BLOCK + i % BLOCK] = v;
            }
        }
        Blocked { rows, n, data }
    }

    /// The weights back as rows x n, row-major.
    pub(super) fn to_rows(&self) -> Vec<f64> {
        let n = self.n;
        (0..self.rows * n)
            .map(|k| {
                let (i, j) = (k / n, k % n);
                self.data[(i / BLOCK) * BLOCK * n + j * BLOCK + i % BLOCK]
            })
            .collect()
    }

    /// out_i = w_i . y for every row (`y` of n values, `out` of one per row).
    pub(super) fn apply(&self, y: &[f64], out: &mut [f64]) {
        project(&self.data, y, out);
    }
}

crate::simd::multiversion! {
    /// [`Blocked::apply`] on the blocks `data`.
    fn project(data: &[f64], y: &[f64], out: &mut [f64]) => project_kernel
}

#[inline(always)]
fn project_kernel(data: &[f64], y: &[f64], out: &mut [f64]) {
    let n = y.len();
    let whole = n - n % LANES;
    for (o, block) in out.chunks_mut(BLOCK).zip(data.chunks_exact(BLOCK * n)) {
        // acc[k]: lane k of the block's rows.
        let mut acc = [[0.0f64; BLOCK]; LANES];
        for (cols, yc) in block[..whole * BLOCK]
            .chunks_exact(LANES * BLOCK)
            .zip(y.chunks_exact(LANES))
        {
            for k in 0..LANES {
                let col = cols[k * BLOCK..(k + 1) * BLOCK]
                    .try_into()
                    .expect("a column");
                add_scaled(&mut acc[k], col, yc[k]);
            }
        }
        let mut tail = [0.0f64; BLOCK];
        for (col, &yj) in block[whole * BLOCK..].chunks_exact(BLOCK).zip(&y[whole..]) {
            add_scaled(&mut tail, col.try_into().expect("a column"), yj);
        }
        let pair = |a: &[f64; BLOCK], b: &[f64; BLOCK]| -> [f64; BLOCK] {
            std::array::from_fn(|r| a[r] + b[r])
        };
        let sum = pair(
            &pair(&pair(&acc[0], &acc[4]), &pair(&acc[1], &acc[5])),
            &pair(&pair(&acc[2], &acc[6]), &pair(&acc[3], &acc[7])),
        );
        for ((o, s), t) in o.iter_mut().zip(sum).zip(tail) {
            *o = s + t;
        }
    }
}

/// acc += w * y, one vector operation for the block's rows.
#[inline(always)]
fn add_scaled(acc: &mut [f64; BLOCK], w: &[f64; BLOCK], y: f64) {
    for (a, &v) in acc.iter_mut().zip(w) {
        *a += v * y;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Against each row's dot product written out in the same lane order (so to the bit),
    /// for widths with and without a tail and a last block of fewer rows.
    #[test]
    fn equals_the_lane_sums_of_each_row() {
        for (rows, n) in [(19, 21), (16, 8), (3, 5), (9, 192)] {
            let w: Vec<f64> = (0..rows * n)
                .map(|k| (((k * 7919) % 101) as f64 - 50.0) / 7.0)
                .collect();
            let y: Vec<f64> = (0..n)
                .map(|k| ((k * 31) % 17) as f64 * 0.37 - 2.0)
                .collect();
            let b = Blocked::new(&w, n);
            assert_eq!(b.to_rows(), w);
            let mut out = vec![f64::NAN; rows];
            b.apply(&y, &mut out);
            let whole = n - n % LANES;
            for (i, row) in w.chunks_exact(n).enumerate() {
                let mut lane = [0.0; LANES];
                for j in 0..whole {
                    lane[j % LANES] += row[j] * y[j];
                }
                let tail = (whole..n).fold(0.0, |t, j| t + row[j] * y[j]);
                let l = |k: usize| lane[k];
                let want = ((l(0) + l(4)) + (l(1) + l(5))) + ((l(2) + l(6)) + (l(3) + l(7))) + tail;
                assert_eq!(out[i].to_bits(), want.to_bits(), "row {i} of {rows} x {n}");
            }
        }
    }
}
