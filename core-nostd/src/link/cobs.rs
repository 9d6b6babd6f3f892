//! Consistent Overhead Byte Stuffing (Cheshire & Baker, 1999): turns any byte string into one without zero
//! bytes, so that a single `0x00` can delimit frames on a serial line. The overhead is at most one byte per
//! 254 bytes of input, plus one.
//!
//! ```
//! use pacoh_core::link::cobs;
//! let mut enc = [0u8; 8];
//! let n = cobs::encode(&[0x11, 0x00, 0x22], &mut enc).unwrap();
//! assert_eq!(&enc[..n], &[0x02, 0x11, 0x02, 0x22]);
//! let mut dec = [0u8; 8];
//! let m = cobs::decode(&enc[..n], &mut dec).unwrap();
//! assert_eq!(&dec[..m], &[0x11, 0x00, 0x22]);
//! ```

/// Why a COBS encoding or decoding failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum CobsError {
    /// The output buffer is too small.
    BufferTooSmall,
    /// The input contains a zero byte (a decoder input never does: zeros delimit frames).
    ZeroByte,
    /// A code byte points past the end of the input.
    Truncated,
}

impl core::fmt::Display for CobsError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            CobsError::BufferTooSmall => "COBS output buffer too small",
            CobsError::ZeroByte => "zero byte inside a COBS frame",
            CobsError::Truncated => "COBS frame truncated",
        })
    }
}

impl core::error::Error for CobsError {}

/// The most bytes [`encode`] writes for `n` input bytes.
pub const fn max_encoded_len(n: usize) -> usize {
    n + n / 254 + 1
}

/// Encodes `src` into `dst` (without the trailing `0x00` delimiter); returns the encoded length.
pub fn encode(src: &[u8], dst: &mut [u8]) -> Result<usize, CobsError> {
    let mut out = 0usize; // next free byte of dst
    let mut code_at = 0usize; // where the current block's code byte goes
    let mut code: u8 = 1;
    put(dst, code_at, 0)?;
    out += 1;
    for &b in src {
        if b == 0 {
            put(dst, code_at, code)?;
            code_at = out;
            put(dst, out, 0)?;
            out += 1;
            code = 1;
        } else {
            put(dst, out, b)?;
            out += 1;
            code += 1;
            if code == 0xFF {
                put(dst, code_at, code)?;
                code_at = out;
                put(dst, out, 0)?;
                out += 1;
                code = 1;
            }
        }
    }
    put(dst, code_at, code)?;
    Ok(out)
}

fn put(dst: &mut [u8], at: usize, b: u8) -> Result<(), CobsError> {
    *dst.get_mut(at).ok_or(CobsError::BufferTooSmall)? = b;
    Ok(())
}

/// Decodes one COBS block sequence `src` (without its `0x00` delimiter) into `dst`; returns the decoded
/// length.
pub fn decode(src: &[u8], dst: &mut [u8]) -> Result<usize, CobsError> {
    let mut i = 0usize;
    let mut out = 0usize;
    while i < src.len() {
        let code = *src.get(i).ok_or(CobsError::Truncated)?;
        if code == 0 {
            return Err(CobsError::ZeroByte);
        }
        i += 1;
        let run = usize::from(code) - 1;
        let block = src.get(i..i + run).ok_or(CobsError::Truncated)?;
        if block.contains(&0) {
            return Err(CobsError::ZeroByte);
        }
        dst.get_mut(out..out + run)
            .ok_or(CobsError::BufferTooSmall)?
            .copy_from_slice(block);
        out += run;
        i += run;
        // A block shorter than 254 bytes stands for a zero, except at the very end.
        if code != 0xFF && i < src.len() {
            put(dst, out, 0)?;
            out += 1;
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn roundtrip(src: &[u8]) -> Vec<u8> {
        let mut enc = vec![0u8; max_encoded_len(src.len())];
        let n = encode(src, &mut enc).unwrap();
        assert!(!enc[..n].contains(&0), "encoded data holds a zero");
        let mut dec = vec![0u8; src.len()];
        let m = decode(&enc[..n], &mut dec).unwrap();
        dec.truncate(m);
        dec
    }

    #[test]
    fn known_vectors() {
        // Examples from the COBS paper / Wikipedia.
        let cases: &[(&[u8], &[u8])] = &[
            (&[], &[0x01]),
            (&[0x00], &[0x01, 0x01]),
            (&[0x00, 0x00], &[0x01, 0x01, 0x01]),
            (&[0x11, 0x22, 0x00, 0x33], &[0x03, 0x11, 0x22, 0x02, 0x33]),
            (&[0x11, 0x22, 0x33, 0x44], &[0x05, 0x11, 0x22, 0x33, 0x44]),
            (&[0x11, 0x00, 0x00, 0x00], &[0x02, 0x11, 0x01, 0x01, 0x01]),
        ];
        for (src, want) in cases {
            let mut enc = [0u8; 16];
            let n = encode(src, &mut enc).unwrap();
            assert_eq!(&enc[..n], *want, "encode {src:02x?}");
            assert_eq!(roundtrip(src), *src);
        }
    }

    #[test]
    fn long_runs_without_zeros() {
        for len in [253usize, 254, 255, 508, 509, 1000] {
            let src: Vec<u8> = (0..len).map(|i| (i % 255 + 1) as u8).collect();
            let mut enc = vec![0u8; max_encoded_len(len)];
            let n = encode(&src, &mut enc).unwrap();
            assert!(n <= max_encoded_len(len));
            assert_eq!(roundtrip(&src), src);
        }
    }

    #[test]
    fn bad_input_is_an_error() {
        let mut dst = [0u8; 16];
        assert_eq!(decode(&[0x05, 0x11], &mut dst), Err(CobsError::Truncated));
        assert_eq!(
            decode(&[0x03, 0x00, 0x11], &mut dst),
            Err(CobsError::ZeroByte)
        );
        assert_eq!(decode(&[0x00], &mut dst), Err(CobsError::ZeroByte));
        let mut small = [0u8; 2];
        assert_eq!(
            decode(&[0x05, 1, 2, 3, 4], &mut small),
            Err(CobsError::BufferTooSmall)
        );
        assert_eq!(
            encode(&[1, 2, 3], &mut small),
            Err(CobsError::BufferTooSmall)
        );
    }

    proptest! {
        #[test]
        fn roundtrips(src in proptest::collection::vec(any::<u8>(), 0..1200)) {
            prop_assert_eq!(roundtrip(&src), src);
        }

        #[test]
        fn decoder_never_panics(src in proptest::collection::vec(any::<u8>(), 0..600)) {
            let mut dst = [0u8; 700];
            let _ = decode(&src, &mut dst);
        }
    }
}
