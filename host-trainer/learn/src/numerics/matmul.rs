//! Small dense matrix products for the networks' layers, without packing.
//!
//! The trainer's products are small (32 × 32 weights times batches of 5 to 32 points) and many (a
//! meta-training step makes ~270). nalgebra hands products of more than 5 rows and columns to
//! `matrixmultiply`, which copies (packs) both operands into aligned buffers it allocates on every call,
//! and does the rest column by column. Here the operands are read in place: `c` is computed in register
//! blocks of up to 32 rows × 4 columns, every step `p` of the inner dimension loading one column of `a`
//! and broadcasting four entries of `b`, with fused multiply-adds where the target has them (then the
//! products are rounded once, as in `matrixmultiply`'s own kernels).

/// `a · b + c` with one rounding where the target has fused multiply-add, two otherwise (the products'
/// kernels here and in [`crate::numerics::panel`]).
#[inline(always)]
pub(crate) fn fma(a: f32, b: f32, c: f32) -> f32 {
    if cfg!(target_feature = "fma") {
        a.mul_add(b, c)
    } else {
        a * b + c
    }
}

/// The right operand of a product: entry `(p, j)` at `data[p * rs + j * cs]`.
#[derive(Clone, Copy, Debug)]
pub struct Strided<'a> {
    /// The entries.
    pub data: &'a [f32],
    /// Step between rows.
    pub rs: usize,
    /// Step between columns.
    pub cs: usize,
}

impl<'a> Strided<'a> {
    /// A column-major `k × n` matrix.
    pub fn col_major(data: &'a [f32], k: usize) -> Self {
        Self { data, rs: 1, cs: k }
    }

    /// The transpose of a column-major `n × k` matrix (`data` holds `n × k`; the operand is `k × n`).
    pub fn transposed(data: &'a [f32], n: usize) -> Self {
        Self { data, rs: n, cs: 1 }
    }
}

/// Columns of `c` per register block.
const NR: usize = 4;

/// Where a register block of `c` (`m` rows, column-major) sits: rows from `r0`, `nr ≤ NR` columns from `j0`.
#[derive(Clone, Copy)]
struct Place {
    m: usize,
    r0: usize,
    j0: usize,
    nr: usize,
}

impl Place {
    /// Rows `r0..r0 + rows` of the block's columns of `c` into the first `rows` lanes of `acc`.
    #[inline(always)]
    fn load<const MR: usize>(self, c: &[f32], acc: &mut [[f32; MR]; NR], rows: usize) {
        for (q, aq) in acc.iter_mut().enumerate().take(self.nr) {
            let at = (self.j0 + q) * self.m + self.r0;
            aq[..rows].copy_from_slice(&c[at..at + rows]);
        }
    }

    /// The first `rows` lanes of `acc` back into the block's entries of `c`.
    #[inline(always)]
    fn store<const MR: usize>(self, c: &mut [f32], acc: &[[f32; MR]; NR], rows: usize) {
        for (q, aq) in acc.iter().enumerate().take(self.nr) {
            let at = (self.j0 + q) * self.m + self.r0;
            c[at..at + rows].copy_from_slice(&aq[..rows]);
        }
    }
}

/// One block of `MR` full rows of `c = a·b (+ c)`.
#[inline(always)]
fn block<const MR: usize>(
    k: usize,
    a: &[f32],
    b: Strided<'_>,
    c: &mut [f32],
    at: Place,
    accumulate: bool,
) {
    let (m, r0, j0, nr) = (at.m, at.r0, at.j0, at.nr);
    let mut acc = [[0.0f32; MR]; NR];
    if accumulate {
        at.load(c, &mut acc, MR);
    }
    if nr == NR {
        for p in 0..k {
            let col = &a[p * m + r0..p * m + r0 + MR];
            let bv: [f32; NR] = std::array::from_fn(|q| b.data[p * b.rs + (j0 + q) * b.cs]);
            for q in 0..NR {
                for t in 0..MR {
                    acc[q][t] = fma(col[t], bv[q], acc[q][t]);
                }
            }
        }
    } else {
        for p in 0..k {
            let col = &a[p * m + r0..p * m + r0 + MR];
            for (q, aq) in acc.iter_mut().enumerate().take(nr) {
                let bv = b.data[p * b.rs + (j0 + q) * b.cs];
                for (t, &v) in aq.iter_mut().zip(col) {
                    *t = fma(v, bv, *t);
                }
            }
        }
    }
    at.store(c, &acc, MR);
}

/// The last `m − r0 < 8` rows of a column block (an output layer of fewer than 8 units, say), computed
/// 8 rows wide on `padded`, those rows of `a` copied into columns of 8 with zeros below (`8 × k`), so that
/// the multiply-adds stay vector operations.
fn tail_block(
    k: usize,
    padded: &[f32],
    b: Strided<'_>,
    c: &mut [f32],
    at: Place,
    accumulate: bool,
) {
    const MR: usize = 8;
    let mr = at.m - at.r0;
    debug_assert!(mr < MR);
    let (j0, nr) = (at.j0, at.nr);
    let mut acc = [[0.0f32; MR]; NR];
    if accumulate {
        at.load(c, &mut acc, mr);
    }
    for (p, col) in padded.chunks_exact(MR).take(k).enumerate() {
        let bv: [f32; NR] = std::array::from_fn(|q| {
            if q < nr {
                b.data[p * b.rs + (j0 + q) * b.cs]
            } else {
                0.0
            }
        });
        for q in 0..NR {
            for t in 0..MR {
                acc[q][t] = fma(col[t], bv[q], acc[q][t]);
            }
        }
    }
    at.store(c, &acc, mr);
}

/// `c (m × n) = a · b`, or `c += a · b` when `accumulate`: `a` column-major `m × k` (read in place),
/// `b` a `k × n` [`Strided`] operand, `c` column-major.
pub fn mm_nn(
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    b: Strided<'_>,
    c: &mut [f32],
    accumulate: bool,
) {
    assert!(a.len() >= m * k && c.len() >= m * n, "mm_nn: operand sizes");
    // Rows in full blocks of 32 and 8; what is left goes through one 1-row or padded 8-row block.
    let full = m - m % 8;
    for j0 in (0..n).step_by(NR) {
        let nr = NR.min(n - j0);
        let at = |r0| Place { m, r0, j0, nr };
        let mut r0 = 0;
        while r0 + 32 <= m {
            block::<32>(k, a, b, c, at(r0), accumulate);
            r0 += 32;
        }
        while r0 + 8 <= m {
            block::<8>(k, a, b, c, at(r0), accumulate);
            r0 += 8;
        }
        if m - r0 == 1 {
            // one row (a one-output layer): scalar chains beat a mostly empty 8-wide block
            block::<1>(k, a, b, c, at(r0), accumulate);
        }
    }
    let mr = m - full;
    if mr >= 2 {
        // Padded once for all column blocks (copying a column per step of every block cost more than the
        // products: 6×32×100 took 4.5× nalgebra's time).
        // On the stack for the networks' layer widths (k ≤ 64), so that a product allocates nothing.
        const STACK_K: usize = 64;
        let mut stack = [0.0f32; 8 * STACK_K];
        let mut heap = Vec::new();
        let padded: &mut [f32] = if k <= STACK_K {
            &mut stack[..8 * k]
        } else {
            heap.resize(8 * k, 0.0);
            &mut heap
        };
        for (p, col) in padded.chunks_exact_mut(8).enumerate() {
            col[..mr].copy_from_slice(&a[p * m + full..p * m + m]);
        }
        for j0 in (0..n).step_by(NR) {
            let at = Place {
                m,
                r0: full,
                j0,
                nr: NR.min(n - j0),
            };
            tail_block(k, padded, b, c, at, accumulate);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn products_match_a_naive_loop() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for (m, n, k) in [
            (32, 20, 32),
            (32, 5, 1),
            (1, 20, 32),
            (41, 7, 9),
            (6, 32, 32),
            (3, 1, 2),
            (47, 6, 5),
            (14, 5, 7),
            (38, 6, 3),
            (6, 9, 70),
        ] {
            let a: Vec<f32> = (0..m * k).map(|_| rng.random_range(-1.0f32..1.0)).collect();
            let bd: Vec<f32> = (0..k * n).map(|_| rng.random_range(-1.0f32..1.0)).collect();
            let c0: Vec<f32> = (0..m * n).map(|_| rng.random_range(-1.0f32..1.0)).collect();
            // b column-major k × n, and the same matrix given as the transpose of its n × k copy
            let bt: Vec<f32> = (0..n * k).map(|i| bd[(i / n) + (i % n) * k]).collect();
            for (b, name) in [
                (Strided::col_major(&bd, k), "column-major"),
                (Strided::transposed(&bt, n), "transposed"),
            ] {
                for accumulate in [false, true] {
                    let mut c = c0.clone();
                    mm_nn(m, n, k, &a, b, &mut c, accumulate);
                    for j in 0..n {
                        for r in 0..m {
                            let mut want: f64 = (0..k)
                                .map(|p| f64::from(a[p * m + r]) * f64::from(bd[j * k + p]))
                                .sum();
                            if accumulate {
                                want += f64::from(c0[j * m + r]);
                            }
                            let got = f64::from(c[j * m + r]);
                            assert!(
                                (got - want).abs() < 1e-5,
                                "({m},{n},{k}) {name} acc {accumulate} [{r},{j}]: {got} vs {want}"
                            );
                        }
                    }
                }
            }
        }
    }
}
