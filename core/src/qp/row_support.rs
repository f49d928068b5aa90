//! Where a row of A can be nonzero, found once per sparsity: the solver's products with a
//! row cost its nonzeros, not its length.

use super::problem::dot;

/// Where a row of A can be nonzero: the columns `a, a + s, a + 2s, …` below `b` (stride
/// s ≥ 1) and the column range `[c, d)`, with a ≤ b ≤ c ≤ d and the zeros outside exact.
/// Found per solve by splitting the row's span before its last block of nonzeros when
/// zeros separate that block from the rest, and by the spacing of the first part's
/// nonzeros: a constraint on one joint over the first k nodes of a horizon (a nonzero
/// every 6 columns) plus one slack at the end costs its k entries in every product with
/// A, a Cartesian constraint its k nodes, never the whole row.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub(super) struct RowSupport {
    first: (u16, u16),
    stride: u16,
    second: (u16, u16),
}

impl RowSupport {
    pub(super) const EMPTY: RowSupport = RowSupport {
        first: (0, 0),
        stride: 1,
        second: (0, 0),
    };

    /// The support of `row`: three scans that stop at the first nonzero (from the front,
    /// from the back, and back from the last block), then one over the first part for its
    /// stride.
    pub(super) fn of(row: &[f64]) -> Self {
        let Some(start) = row.iter().position(|v| *v != 0.0) else {
            return Self::EMPTY;
        };
        let last = row.iter().rposition(|v| *v != 0.0).unwrap_or(start);
        // The last block: back from `last` to the first zero, then on to the next nonzero.
        let block = row[..last]
            .iter()
            .rposition(|v| *v == 0.0)
            .map_or(start, |z| z + 1);
        let before = row[..block].iter().rposition(|v| *v != 0.0);
        let (first, second) = match before {
            Some(b) if b >= start => ((start, b + 1), (block, last + 1)),
            _ => ((start, last + 1), (last + 1, last + 1)),
        };
        let stride = Self::stride_of(&row[first.0..first.1]);
        let c = |j: usize| j as u16;
        RowSupport {
            first: (c(first.0), c(first.1)),
            stride: c(stride),
            second: (c(second.0), c(second.1)),
        }
    }

    /// The spacing s of the nonzeros of `part` (which starts with one) when every nonzero
    /// sits at a multiple of s, else 1.
    fn stride_of(part: &[f64]) -> usize {
        let Some(s) = part.iter().skip(1).position(|v| *v != 0.0).map(|p| p + 1) else {
            return 1;
        };
        if s == 1 {
            return 1;
        }
        let regular = part
            .chunks(s)
            .all(|lattice_cell| lattice_cell[1..].iter().all(|v| *v == 0.0));
        if regular {
            s
        } else {
            1
        }
    }

    /// Σ `row[j]·v[j]` over the support.
    #[inline(always)]
    pub(super) fn dot(&self, row: &[f64], v: &[f64]) -> f64 {
        let (a, b) = (self.first.0 as usize, self.first.1 as usize);
        let (c, d) = (self.second.0 as usize, self.second.1 as usize);
        let mut sum = if self.stride == 1 {
            dot(&row[a..b], &v[a..b])
        } else {
            let stride = self.stride as usize;
            let (row, v) = (&row[a..b], &v[a..b]);
            let mut s = 0.0;
            for (r, x) in row.iter().step_by(stride).zip(v.iter().step_by(stride)) {
                s += r * x;
            }
            s
        };
        if c < d {
            sum += dot(&row[c..d], &v[c..d]);
        }
        sum
    }

    /// True if every nonzero of `row` lies in the support.
    pub(super) fn covers(&self, row: &[f64]) -> bool {
        let [a, b] = self.ranges();
        let stride = self.stride as usize;
        row.iter().enumerate().all(|(j, v)| {
            *v == 0.0 || (a.contains(&j) && (j - a.start) % stride == 0) || b.contains(&j)
        })
    }

    /// The two column ranges (the first one's whole hull).
    #[inline]
    pub(super) fn ranges(&self) -> [core::ops::Range<usize>; 2] {
        [
            self.first.0 as usize..self.first.1 as usize,
            self.second.0 as usize..self.second.1 as usize,
        ]
    }

    /// The support of the row cut to its first `n` columns.
    #[inline]
    pub(super) fn cut_to(&self, n: usize) -> Self {
        let c = |j: u16| j.min(n as u16);
        RowSupport {
            first: (c(self.first.0), c(self.first.1)),
            stride: self.stride,
            second: (c(self.second.0), c(self.second.1)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::RowSupport;

    #[test]
    fn row_support_splits_before_the_last_block() {
        let row = [0.0, 1.0, 0.0, 2.0, 0.0, 0.0, 0.0, 3.0, 4.0, 0.0];
        let s = RowSupport::of(&row);
        assert_eq!(s.ranges(), [1..4, 7..9]);
        let v = [1.0; 10];
        assert_eq!(s.dot(&row, &v), 10.0);
        let dense = [1.0, 2.0, 3.0];
        assert_eq!(RowSupport::of(&dense).ranges(), [0..3, 3..3]);
        assert_eq!(RowSupport::of(&[0.0; 4]).ranges(), [0..0, 0..0]);
        // A nonzero every third column, then a block: the first part is strided.
        let row = [
            0.0, 1.0, 0.0, 0.0, 2.0, 0.0, 0.0, 3.0, 0.0, 0.0, 0.0, 4.0, 5.0,
        ];
        let s = RowSupport::of(&row);
        assert_eq!((s.ranges(), s.stride), ([1..8, 11..13], 3));
        assert_eq!(s.dot(&row, &[1.0; 13]), 15.0);
        // Every nonzero lies in the support and products over it are exact, whatever the
        // pattern.
        for pattern in 0u32..(1 << 12) {
            let row: [f64; 12] =
                core::array::from_fn(|j| f64::from((pattern >> j) & 1) * (j + 1) as f64);
            let s = RowSupport::of(&row);
            let [a, b] = s.ranges();
            assert!(s.covers(&row), "{pattern:b}");
            assert!(a.end <= b.start || b.is_empty());
            let v: [f64; 12] = core::array::from_fn(|j| (j * j) as f64 + 1.0);
            let exact: f64 = row.iter().zip(&v).map(|(x, y)| x * y).sum();
            assert_eq!(s.dot(&row, &v), exact, "{pattern:b}");
            let cut = s.cut_to(7);
            let exact7: f64 = row[..7].iter().zip(&v).map(|(x, y)| x * y).sum();
            assert_eq!(cut.dot(&row, &v), exact7, "{pattern:b}");
        }
    }
}
