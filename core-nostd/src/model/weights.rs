//! Read-in-place views of little-endian `f32` arrays stored in a byte slice (flash, a file, a buffer).
//!
//! Weights are never copied into RAM as a whole. When the bytes happen to be 4-byte aligned (an image placed
//! at an aligned flash address: the image format pads its payload to a multiple of 4 bytes), the view is a
//! plain `&[f32]` obtained without `unsafe` through `bytemuck`, and the dense kernels run on it directly; the
//! compiler can then use word and multi-word FPU loads. Otherwise every value is decoded with
//! [`f32::from_le_bytes`], one column at a time. Both paths do the same arithmetic in the same order, so they
//! give bit-identical results.

/// A borrowed array of little-endian `f32` values.
#[derive(Clone, Copy, Debug)]
pub enum F32Slice<'a> {
    /// Aligned storage on a little-endian machine: read directly.
    Aligned(&'a [f32]),
    /// Any alignment: each value is decoded from its four bytes (length is a multiple of 4).
    Bytes(&'a [u8]),
}

impl<'a> F32Slice<'a> {
    /// Views `bytes` as `f32` values. Trailing bytes that do not form a whole value are ignored.
    pub fn new(bytes: &'a [u8]) -> Self {
        let whole = bytes.get(..bytes.len() / 4 * 4).unwrap_or(&[]);
        #[cfg(target_endian = "little")]
        if let Ok(floats) = bytemuck::try_cast_slice::<u8, f32>(whole) {
            return F32Slice::Aligned(floats);
        }
        F32Slice::Bytes(whole)
    }

    /// Number of values.
    pub fn len(&self) -> usize {
        match self {
            F32Slice::Aligned(f) => f.len(),
            F32Slice::Bytes(b) => b.len() / 4,
        }
    }

    /// Whether there are no values.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Value `i`, or `None` past the end.
    pub fn get(&self, i: usize) -> Option<f32> {
        match self {
            F32Slice::Aligned(f) => f.get(i).copied(),
            F32Slice::Bytes(b) => {
                let chunk = b.get(i.checked_mul(4)?..)?.first_chunk::<4>()?;
                Some(f32::from_le_bytes(*chunk))
            }
        }
    }

    /// Splits into the first `n` values and the rest; `None` if there are fewer than `n`.
    pub fn split_at(&self, n: usize) -> Option<(F32Slice<'a>, F32Slice<'a>)> {
        match self {
            F32Slice::Aligned(f) => f
                .split_at_checked(n)
                .map(|(a, b)| (F32Slice::Aligned(a), F32Slice::Aligned(b))),
            F32Slice::Bytes(b) => b
                .split_at_checked(n.checked_mul(4)?)
                .map(|(a, b)| (F32Slice::Bytes(a), F32Slice::Bytes(b))),
        }
    }

    /// Consecutive runs of `n` values, in order (the last one shorter if `n` does not divide the length);
    /// nothing for `n = 0`.
    pub fn chunks(&self, n: usize) -> Chunks<'a> {
        Chunks { rest: *self, n }
    }

    /// Copies the first `min(self.len(), N)` values into `out`, with one match on the storage (the
    /// per-element branching of [`F32Slice::iter`] costs a few instructions per value on the Cortex-M4F, and a
    /// fixed-size target lets the loop's length be known at compile time).
    #[inline(always)]
    pub fn copy_into<const N: usize>(&self, out: &mut [f32; N]) {
        match self {
            F32Slice::Aligned(f) => {
                for (o, &v) in out.iter_mut().zip(*f) {
                    *o = v;
                }
            }
            F32Slice::Bytes(b) => {
                for (o, c) in out.iter_mut().zip(b.as_chunks::<4>().0) {
                    *o = f32::from_le_bytes(*c);
                }
            }
        }
    }

    /// Iterates over the values in order.
    pub fn iter(&self) -> impl Iterator<Item = f32> + 'a {
        let (aligned, bytes): (&'a [f32], &'a [u8]) = match *self {
            F32Slice::Aligned(f) => (f, &[]),
            F32Slice::Bytes(b) => (&[], b),
        };
        aligned.iter().copied().chain(
            bytes
                .as_chunks::<4>()
                .0
                .iter()
                .map(|c| f32::from_le_bytes(*c)),
        )
    }
}

/// The iterator of [`F32Slice::chunks`].
#[derive(Clone, Debug)]
pub struct Chunks<'a> {
    rest: F32Slice<'a>,
    n: usize,
}

impl<'a> Iterator for Chunks<'a> {
    type Item = F32Slice<'a>;

    fn next(&mut self) -> Option<F32Slice<'a>> {
        if self.n == 0 || self.rest.is_empty() {
            return None;
        }
        let (head, tail) = self.rest.split_at(self.n.min(self.rest.len()))?;
        self.rest = tail;
        Some(head)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn aligned_and_unaligned_views_read_the_same_values() {
        let values = [1.5f32, -2.25, 3.0e-7, f32::MAX, 0.0];
        let mut bytes = [0u8; 24];
        for (i, v) in values.iter().enumerate() {
            bytes[1 + 4 * i..5 + 4 * i].copy_from_slice(&v.to_le_bytes());
        }
        // Offsets 0..=3 of the same buffer: exactly one is 4-aligned, three are not.
        let mut kinds = [0usize; 2];
        for off in 0..4 {
            let mut shifted = [0u8; 24];
            shifted[off..off + 20].copy_from_slice(&bytes[1..21]);
            let view = F32Slice::new(&shifted[off..off + 20]);
            kinds[matches!(view, F32Slice::Aligned(_)) as usize] += 1;
            assert_eq!(view.len(), 5);
            let read: heapless::Vec<f32, 5> = view.iter().collect();
            assert_eq!(read.as_slice(), &values);
            assert_eq!(view.get(4), Some(0.0));
            assert_eq!(view.get(5), None);
            let (a, b) = view.split_at(2).unwrap();
            assert_eq!((a.len(), b.len(), b.get(0)), (2, 3, Some(3.0e-7)));
            assert!(view.split_at(6).is_none());
            let runs: heapless::Vec<usize, 3> = view.chunks(2).map(|c| c.len()).collect();
            assert_eq!(runs.as_slice(), &[2, 2, 1]);
            assert_eq!(view.chunks(0).count(), 0);
        }
        assert_eq!(kinds, [3, 1]);
    }
}
