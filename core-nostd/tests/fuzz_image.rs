//! Property tests and a bounded fuzzer for the image decoder: no byte string makes it panic, whatever it
//! accepts is consistent (prefix and exact decoding agree, the payload is aligned, a forward pass runs),
//! and every single-bit corruption of a valid image is refused.
//!
//! The number of cases comes from `PACOH_FUZZ_CASES` (default 512 per property); CI's test pass runs it
//! with 100 000 (`scripts/test.sh`) as its bounded fuzzing step. Mutations start from valid images and half of
//! them get their CRC recomputed, so that they reach the validation behind the CRC check.

mod common;
use common::*;

use pacoh_core::device::presets::predict_car;
use pacoh_core::{ImageError, ModelImage};
use proptest::prelude::*;

fn cases() -> u32 {
    std::env::var("PACOH_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(512)
}

/// Decodes `bytes` both ways and checks what must hold for any input.
fn check(bytes: &[u8]) {
    match ModelImage::parse_prefix(bytes) {
        Ok(img) => {
            assert!(img.total_len() <= bytes.len());
            assert_eq!(img.payload_offset() % 4, 0);
            let exact = ModelImage::parse(bytes);
            if img.total_len() == bytes.len() {
                assert!(exact.is_ok());
            } else {
                assert_eq!(
                    exact.err(),
                    Some(ImageError::TrailingBytes {
                        extra: bytes.len() - img.total_len()
                    })
                );
            }
            // An accepted image must also run without panicking (car images through the firmware's code).
            let _ = predict_car(&img, &[0.5; 8]);
        }
        Err(e) => {
            assert!(!e.to_string().is_empty());
            assert!(ModelImage::parse(bytes).is_err());
        }
    }
}

#[derive(Clone, Debug)]
enum Mutation {
    Flip { at: usize, bit: u8 },
    Set { at: usize, value: u8 },
    Truncate { len: usize },
    Insert { at: usize, bytes: Vec<u8> },
    Remove { at: usize, n: usize },
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        (any::<usize>(), 0u8..8).prop_map(|(at, bit)| Mutation::Flip { at, bit }),
        (any::<usize>(), any::<u8>()).prop_map(|(at, value)| Mutation::Set { at, value }),
        any::<usize>().prop_map(|len| Mutation::Truncate { len }),
        (any::<usize>(), proptest::collection::vec(any::<u8>(), 1..8))
            .prop_map(|(at, bytes)| Mutation::Insert { at, bytes }),
        (any::<usize>(), 1usize..16).prop_map(|(at, n)| Mutation::Remove { at, n }),
    ]
}

fn apply(image: &mut Vec<u8>, m: &Mutation) {
    let n = image.len().max(1);
    match m {
        Mutation::Flip { at, bit } => {
            if let Some(b) = image.get_mut(at % n) {
                *b ^= 1 << bit;
            }
        }
        Mutation::Set { at, value } => {
            if let Some(b) = image.get_mut(at % n) {
                *b = *value;
            }
        }
        Mutation::Truncate { len } => image.truncate(len % n),
        Mutation::Insert { at, bytes } => {
            let at = at % n;
            image.splice(at..at, bytes.iter().copied());
        }
        Mutation::Remove { at, n: k } => {
            let at = at % n;
            let end = (at + k).min(image.len());
            if at < end {
                image.drain(at..end);
            }
        }
    }
}

/// Mutations aimed at the header (where the structure is): offsets below 200 most of the time.
fn header_biased(m: Mutation) -> Mutation {
    match m {
        Mutation::Flip { at, bit } => Mutation::Flip { at: at % 200, bit },
        Mutation::Set { at, value } => Mutation::Set {
            at: at % 200,
            value,
        },
        other => other,
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(), failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
        check(&bytes);
    }

    #[test]
    fn random_bytes_after_the_magic_never_panic(tail in proptest::collection::vec(any::<u8>(), 0..512)) {
        let mut bytes = b"PCOH\x01".to_vec();
        bytes.extend(tail);
        check(&bytes);
    }

    #[test]
    fn mutated_images_never_panic(
        which in 0usize..5,
        muts in proptest::collection::vec(mutation(), 1..4),
        header_only in any::<bool>(),
        refix_crc in any::<bool>(),
    ) {
        let mut img = match which {
            0 => valid_image(&small_arch(), false),
            1 => valid_image(&small_arch(), true),
            2 => valid_actor_image(true),
            3 => valid_grbal_image(&car_arch(), 0.003, 32),
            _ => valid_image(&car_arch(), false),
        };
        for m in &muts {
            let m = if header_only { header_biased(m.clone()) } else { m.clone() };
            apply(&mut img, &m);
        }
        if refix_crc && img.len() >= 4 {
            fix_crc(&mut img);
        }
        check(&img);
    }

    #[test]
    fn single_bit_flips_are_always_detected(at in any::<usize>(), bit in 0u8..8, kind in 0u8..3) {
        let mut img = match kind {
            0 => valid_actor_image(true),
            1 => valid_grbal_image(&small_arch(), 0.01, 8),
            _ => valid_image(&small_arch(), true),
        };
        let n = img.len();
        img[at % n] ^= 1 << bit;
        prop_assert!(ModelImage::parse(&img).is_err());
    }
}
