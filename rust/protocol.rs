//! Measurement protocols: which electrode pairs drive current and which pairs are read.

use crate::error::{Error, Result};

/// Drive pairs (a, b): +1 A into electrode a, out of b. For each drive pattern, the
/// measurement pairs (n, m), each reading v = U_n - U_m (pyEIT's order and sign).
#[derive(Debug, Clone, PartialEq)]
pub struct Protocol {
    n_electrodes: usize,
    drive: Vec<[usize; 2]>,
    meas: Vec<Vec<[usize; 2]>>,
}

impl Protocol {
    pub fn new(
        n_electrodes: usize,
        drive: Vec<[usize; 2]>,
        meas: Vec<Vec<[usize; 2]>>,
    ) -> Result<Self> {
        if drive.is_empty() {
            return Err(Error::arg(
                "drive_pairs",
                "expected at least one drive pair",
            ));
        }
        if meas.len() != drive.len() {
            return Err(Error::arg(
                "meas_pairs",
                format!(
                    "expected one list of measurement pairs per drive pattern ({}), got {}",
                    drive.len(),
                    meas.len()
                ),
            ));
        }
        for (k, d) in drive.iter().enumerate() {
            check_pair("drive_pairs", k, d, n_electrodes)?;
        }
        for (k, pattern) in meas.iter().enumerate() {
            for p in pattern {
                check_pair("meas_pairs", k, p, n_electrodes)?;
            }
        }
        if meas.iter().all(|m| m.is_empty()) {
            return Err(Error::arg("meas_pairs", "the protocol measures nothing"));
        }
        Ok(Protocol {
            n_electrodes,
            drive,
            meas,
        })
    }

    /// pyEIT's `protocol.create(L, dist_exc, step_meas, parser_meas="std")`: drive pairs
    /// (i, i + dist_exc), measurement pairs (j + step, j) for j = 0..L, pairs touching a
    /// driven electrode dropped.
    pub fn pyeit_std(n_electrodes: usize, dist_exc: usize, step_meas: usize) -> Result<Self> {
        let l = n_electrodes;
        if l < 4 {
            return Err(Error::arg(
                "n_electrodes",
                format!("expected at least 4 electrodes, got {l}"),
            ));
        }
        if dist_exc % l == 0 || step_meas % l == 0 {
            return Err(Error::arg(
                "dist_exc",
                "drive distance and measurement step must not be multiples of the electrode count",
            ));
        }
        // L drive pairs, each with up to L measurement pairs.
        crate::error::ensure_fits(
            "n_electrodes",
            crate::error::checked_count("n_electrodes", &[l, l])?,
            std::mem::size_of::<[usize; 2]>(),
        )?;
        let drive: Vec<[usize; 2]> = (0..l).map(|i| [i, (i + dist_exc) % l]).collect();
        let meas = drive
            .iter()
            .map(|&[a, b]| {
                (0..l)
                    .map(|m| [(m + step_meas) % l, m])
                    .filter(|&[n, m]| n != a && n != b && m != a && m != b)
                    .collect()
            })
            .collect();
        Protocol::new(l, drive, meas)
    }

    /// The paper's protocol: opposite drive, adjacent measurement (192 rows for L = 16).
    pub fn opposite_adjacent(n_electrodes: usize) -> Result<Self> {
        if n_electrodes % 2 != 0 {
            return Err(Error::arg(
                "n_electrodes",
                format!("opposite drive needs an even electrode count, got {n_electrodes}"),
            ));
        }
        Self::pyeit_std(n_electrodes, n_electrodes / 2, 1)
    }

    /// Adjacent drive, adjacent measurement, driven pairs dropped (208 rows for L = 16).
    pub fn adjacent(n_electrodes: usize) -> Result<Self> {
        Self::pyeit_std(n_electrodes, 1, 1)
    }

    pub fn n_electrodes(&self) -> usize {
        self.n_electrodes
    }
    pub fn drive(&self) -> &[[usize; 2]] {
        &self.drive
    }
    pub fn meas(&self) -> &[Vec<[usize; 2]>] {
        &self.meas
    }
    pub fn n_meas(&self) -> usize {
        self.meas.iter().map(Vec::len).sum()
    }
    /// Every measurement row as (a, b, n, m), in output order.
    pub fn rows(&self) -> impl Iterator<Item = [usize; 4]> + '_ {
        self.drive
            .iter()
            .zip(&self.meas)
            .flat_map(|(&[a, b], ms)| ms.iter().map(move |&[n, m]| [a, b, n, m]))
    }
}

fn check_pair(arg: &str, k: usize, p: &[usize; 2], l: usize) -> Result<()> {
    if p[0] >= l || p[1] >= l {
        return Err(Error::arg(
            arg,
            format!("pattern {k}: pair {p:?} refers to an electrode >= {l}"),
        ));
    }
    if p[0] == p[1] {
        return Err(Error::arg(
            arg,
            format!("pattern {k}: pair {p:?} uses one electrode twice"),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn row_counts_match_pyeit() {
        assert_eq!(Protocol::opposite_adjacent(16).unwrap().n_meas(), 192);
        assert_eq!(Protocol::adjacent(16).unwrap().n_meas(), 208);
        let p = Protocol::opposite_adjacent(16).unwrap();
        // pyEIT create(16, 8, 1, "std"): pattern 0 drives (0, 8) and starts with (2, 1).
        assert_eq!(p.drive()[0], [0, 8]);
        assert_eq!(p.meas()[0][0], [2, 1]);
        assert_eq!(p.meas()[0].last(), Some(&[15, 14]));
    }

    #[test]
    fn rejects_out_of_range_pairs() {
        assert!(Protocol::new(4, vec![[0, 4]], vec![vec![[1, 2]]]).is_err());
        assert!(Protocol::new(4, vec![[0, 1]], vec![vec![[2, 2]]]).is_err());
        assert!(Protocol::new(4, vec![[0, 1]], vec![]).is_err());
    }
}
