//! Every decoder error, reached on purpose, and the round trip of valid images.

mod common;
use common::*;

use pacoh_core::device::presets::Car2x32;
use pacoh_core::model::arch::ArchError;
use pacoh_core::model::norm::NormError;
use pacoh_core::{ImageError, ModelImage};
use pacoh_core::{
    image::format::{
        FORMAT_VERSION_GRBAL, GrbalSpec, HeaderV2, MAX_GRBAL_WINDOW, SECTION_ACTOR,
        SECTION_ALEATORIC, SECTION_ENSEMBLE, SECTION_GRBAL, SECTION_QUANT,
    },
    model::actor::ActorArch,
};

fn ens_len(a: &pacoh_core::Arch) -> usize {
    usize::from(a.particles) * a.params_per_particle()
}

#[test]
fn valid_images_round_trip() {
    for ale in [false, true] {
        let a = small_arch();
        let bytes = valid_image(&a, ale);
        let img = ModelImage::parse(&bytes).unwrap();
        assert_eq!(img.arch(), &a);
        assert_eq!(img.total_len(), bytes.len());
        assert_eq!(img.payload_offset() % 4, 0);
        let w: Vec<f32> = img.ensemble_weights().iter().collect();
        assert_eq!(w, weights(ens_len(&a)));
        assert_eq!(img.aleatoric_std().is_some(), ale);
    }
}

#[test]
fn crc_check_value_is_crc32c() {
    assert_eq!(
        pacoh_core::image::format::IMAGE_CRC.checksum(b"123456789"),
        0xe306_9283
    );
}

#[test]
fn wrong_magic() {
    let mut b = valid_image(&small_arch(), false);
    b[0] = b'X';
    assert!(
        matches!(ModelImage::parse(&b), Err(ImageError::BadMagic { found }) if found == *b"XCOH")
    );
}

#[test]
fn unsupported_version() {
    let a = small_arch();
    let mut p = pre();
    p.version = 5;
    let b = assemble(
        &p,
        &header(a, &[(SECTION_ENSEMBLE, ens_len(&a) * 4)]),
        &floats(ens_len(&a), 0.1),
        false,
    );
    assert_eq!(
        ModelImage::parse(&b).err(),
        Some(ImageError::UnsupportedVersion { found: 5 })
    );
    // Version 4 names its integer section: without it the image is incomplete.
    p.version = 4;
    let b = assemble(
        &p,
        &header(a, &[(SECTION_ENSEMBLE, ens_len(&a) * 4)]),
        &floats(ens_len(&a), 0.1),
        false,
    );
    assert_eq!(
        ModelImage::parse(&b).err(),
        Some(ImageError::MissingSection {
            kind: SECTION_QUANT
        })
    );
    // a version-1 header marked as version 2 lacks the actor: it does not decode as a v2 header
    p.version = 2;
    let b = assemble(
        &p,
        &header(a, &[(SECTION_ENSEMBLE, ens_len(&a) * 4)]),
        &floats(ens_len(&a), 0.1),
        false,
    );
    assert!(ModelImage::parse(&b).is_err());
}

fn header_v2(actor: ActorArch, sections: &[(u16, usize)]) -> HeaderV2 {
    let h = header(small_arch(), sections);
    HeaderV2 {
        arch: h.arch,
        norm: h.norm,
        actor,
        sections: h.sections,
    }
}

fn pre_v2() -> pacoh_core::image::format::Preamble {
    let mut p = pre();
    p.version = 2;
    p
}

#[test]
fn actor_images_round_trip_and_planning_images_stay_version_1() {
    for ale in [false, true] {
        let bytes = valid_actor_image(ale);
        let img = ModelImage::parse(&bytes).unwrap();
        assert_eq!(img.version(), 2);
        assert_eq!(img.aleatoric_std().is_some(), ale);
        let actor = img.actor().unwrap();
        assert_eq!(actor.arch, small_actor());
        let w: Vec<f32> = actor.weights.iter().collect();
        assert_eq!(w, weights(small_actor().params()));
        assert_eq!(actor.low.iter().collect::<Vec<_>>(), [-1.0]);
        assert_eq!(actor.high.iter().collect::<Vec<_>>(), [2.0]);
        // the ensemble is read exactly as from the version-1 image
        let v1 = valid_image(&small_arch(), ale);
        let v1 = ModelImage::parse(&v1).unwrap();
        assert_eq!(v1.version(), 1);
        assert!(v1.actor().is_none());
        assert!(
            img.ensemble_weights()
                .iter()
                .eq(v1.ensemble_weights().iter())
        );
    }
}

#[test]
fn actors_for_the_wrong_dimensions_or_bounds_are_refused() {
    let n = ens_len(&small_arch());
    let good = small_actor();
    let wrong = [
        ActorArch {
            state_dim: 3,
            ..good
        },
        ActorArch {
            action_dim: 2,
            ..good
        },
        ActorArch { width: 0, ..good },
        ActorArch { depth: 0, ..good },
    ];
    for actor in wrong {
        let len = actor.section_values();
        let b = assemble(
            &pre_v2(),
            &header_v2(
                actor,
                &[(SECTION_ENSEMBLE, n * 4), (SECTION_ACTOR, len * 4)],
            ),
            &[floats(n, 0.1), floats(len, 0.1)].concat(),
            false,
        );
        assert_eq!(
            ModelImage::parse(&b).err(),
            Some(ImageError::InvalidActor),
            "{actor:?}"
        );
    }
    // an absolute-target model has no state for an actor
    let mut a = small_arch();
    a.target = pacoh_core::Target::Absolute;
    let mut h = header_v2(good, &[(SECTION_ENSEMBLE, n * 4)]);
    h.arch = a;
    let b = assemble(&pre_v2(), &h, &floats(n, 0.1), false);
    assert_eq!(ModelImage::parse(&b).err(), Some(ImageError::InvalidActor));
    // low ≥ high
    let p = good.params();
    for (low, high) in [
        (1.0f32, 1.0f32),
        (2.0, -1.0),
        (-3.0e38, 3.0e38),
        (3.0e38, 3.4e38),
    ] {
        let b = assemble(
            &pre_v2(),
            &header_v2(
                good,
                &[(SECTION_ENSEMBLE, n * 4), (SECTION_ACTOR, (p + 2) * 4)],
            ),
            &[
                floats(n, 0.1),
                floats(p, 0.1),
                floats(1, low),
                floats(1, high),
            ]
            .concat(),
            false,
        );
        assert_eq!(ModelImage::parse(&b).err(), Some(ImageError::InvalidActor));
    }
    // wrong section length, missing, duplicated, non-finite
    let len = good.section_values();
    let cases = [
        (
            vec![(SECTION_ENSEMBLE, n * 4), (SECTION_ACTOR, (len - 1) * 4)],
            ImageError::SizeMismatch,
        ),
        (
            vec![(SECTION_ENSEMBLE, n * 4)],
            ImageError::MissingSection {
                kind: SECTION_ACTOR,
            },
        ),
        (
            vec![
                (SECTION_ENSEMBLE, n * 4),
                (SECTION_ACTOR, len * 4),
                (SECTION_ACTOR, len * 4),
            ],
            ImageError::DuplicateSection {
                kind: SECTION_ACTOR,
            },
        ),
    ];
    for (sections, err) in cases {
        let total: usize = sections.iter().map(|s| s.1).sum();
        let b = assemble(
            &pre_v2(),
            &header_v2(good, &sections),
            &floats(total / 4, 0.1),
            false,
        );
        assert_eq!(ModelImage::parse(&b).err(), Some(err));
    }
    let mut values = [floats(n, 0.1), floats(len, 0.1)].concat();
    values[(n + 2) * 4..(n + 3) * 4].copy_from_slice(&f32::INFINITY.to_le_bytes());
    let b = assemble(
        &pre_v2(),
        &header_v2(good, &[(SECTION_ENSEMBLE, n * 4), (SECTION_ACTOR, len * 4)]),
        &values,
        false,
    );
    assert_eq!(
        ModelImage::parse(&b).err(),
        Some(ImageError::NonFinite {
            kind: SECTION_ACTOR,
            index: 2
        })
    );
}

#[test]
fn truncated_and_trailing() {
    let b = valid_image(&small_arch(), false);
    for cut in [0, 3, 4, 10, b.len() / 2, b.len() - 1] {
        assert!(
            matches!(
                ModelImage::parse(&b[..cut]),
                Err(ImageError::Truncated { .. })
            ),
            "cut at {cut}: {:?}",
            ModelImage::parse(&b[..cut]).err()
        );
    }
    let mut longer = b.clone();
    longer.extend_from_slice(&[0xFF; 7]);
    assert_eq!(
        ModelImage::parse(&longer).err(),
        Some(ImageError::TrailingBytes { extra: 7 })
    );
    // A flash slot: erased bytes after the image are fine for parse_prefix.
    assert_eq!(
        ModelImage::parse_prefix(&longer).unwrap().total_len(),
        b.len()
    );
}

#[test]
fn crc_mismatch() {
    let mut b = valid_image(&small_arch(), false);
    let n = b.len();
    b[n - 10] ^= 1;
    assert!(matches!(
        ModelImage::parse(&b),
        Err(ImageError::CrcMismatch { .. })
    ));
}

#[test]
fn malformed_header_and_padding() {
    let a = small_arch();
    let good = assemble(
        &pre(),
        &header(a, &[(SECTION_ENSEMBLE, ens_len(&a) * 4)]),
        &floats(ens_len(&a), 0.1),
        false,
    );
    // Byte 7 is the first field of the architecture (input_dim varint); 0xFF.. makes it overflow u16.
    let mut b = good.clone();
    b[7] = 0xFF;
    b[8] = 0xFF;
    b[9] = 0xFF;
    fix_crc(&mut b);
    assert_eq!(
        ModelImage::parse(&b).err(),
        Some(ImageError::MalformedHeader)
    );
    // Non-zero padding between header and payload: find architectures whose header needs padding.
    let mut checked = 0;
    for (width, particles) in [(5u16, 3u16), (130, 3), (5, 130), (130, 130)] {
        let a = pacoh_core::Arch {
            width,
            particles,
            ..small_arch()
        };
        let n = ens_len(&a);
        let h = header(a, &[(SECTION_ENSEMBLE, n * 4)]);
        let mut buf = [0u8; 4096];
        let header_end = postcard::to_slice(&pre(), &mut buf).unwrap().len()
            + postcard::to_slice(&h, &mut buf).unwrap().len();
        let mut b = assemble(&pre(), &h, &floats(n, 0.1), false);
        if ModelImage::parse(&b).unwrap().payload_offset() > header_end {
            b[header_end] = 1;
            fix_crc(&mut b);
            assert_eq!(
                ModelImage::parse(&b).err(),
                Some(ImageError::MalformedHeader)
            );
            checked += 1;
        }
    }
    assert!(checked > 0, "no architecture with header padding tried");
}

#[test]
fn invalid_arch() {
    let mut a = small_arch();
    a.width = 0;
    let b = assemble(&pre(), &header(a, &[(SECTION_ENSEMBLE, 0)]), &[], false);
    assert_eq!(
        ModelImage::parse(&b).err(),
        Some(ImageError::InvalidArch(ArchError::OutOfRange))
    );
    let mut a = small_arch();
    a.input_dim = a.output_dim;
    let b = assemble(&pre(), &header(a, &[(SECTION_ENSEMBLE, 0)]), &[], false);
    assert_eq!(
        ModelImage::parse(&b).err(),
        Some(ImageError::InvalidArch(ArchError::DeltaNeedsStateInputs))
    );
}

#[test]
fn arch_mismatch() {
    let a = small_arch();
    let b = valid_image(&a, false);
    let car = car_arch();
    assert_eq!(
        ModelImage::parse_for(&b, &car).err(),
        Some(ImageError::ArchMismatch {
            expected: car,
            found: a
        })
    );
    let img = ModelImage::parse(&b).unwrap();
    assert!(matches!(
        Car2x32::from_image(&img),
        Err(ImageError::ArchMismatch { .. })
    ));
}

#[test]
fn invalid_normalization() {
    let a = small_arch();
    let n = ens_len(&a);
    let mut h = header(a, &[(SECTION_ENSEMBLE, n * 4)]);
    h.norm.input_std[0] = -1.0;
    let b = assemble(&pre(), &h, &floats(n, 0.1), false);
    assert_eq!(
        ModelImage::parse(&b).err(),
        Some(ImageError::InvalidNormalization(NormError::NonPositiveStd))
    );
    h.norm.input_std[0] = f32::INFINITY;
    let b = assemble(&pre(), &h, &floats(n, 0.1), false);
    assert_eq!(
        ModelImage::parse(&b).err(),
        Some(ImageError::InvalidNormalization(NormError::NonFinite))
    );
    h.norm.input_std.pop();
    let b = assemble(&pre(), &h, &floats(n, 0.1), false);
    assert_eq!(
        ModelImage::parse(&b).err(),
        Some(ImageError::InvalidNormalization(NormError::Length))
    );
}

#[test]
fn sizes_that_do_not_add_up() {
    let a = small_arch();
    let n = ens_len(&a);
    let b = assemble(
        &pre(),
        &header(a, &[(SECTION_ENSEMBLE, (n - 1) * 4)]),
        &floats(n - 1, 0.1),
        false,
    );
    assert_eq!(ModelImage::parse(&b).err(), Some(ImageError::SizeMismatch));
    let b = assemble(
        &pre(),
        &header(a, &[(SECTION_ENSEMBLE, n * 4), (SECTION_ALEATORIC, 4)]),
        &[floats(n, 0.1), floats(1, 0.5)].concat(),
        false,
    );
    assert_eq!(ModelImage::parse(&b).err(), Some(ImageError::SizeMismatch));
    // Section lengths that overflow when summed.
    let b = assemble(
        &pre(),
        &header(
            a,
            &[
                (SECTION_ENSEMBLE, u32::MAX as usize),
                (SECTION_ALEATORIC, u32::MAX as usize),
            ],
        ),
        &[],
        false,
    );
    assert!(ModelImage::parse(&b).is_err());
}

#[test]
fn missing_duplicate_and_unsupported_sections() {
    let a = small_arch();
    let n = ens_len(&a);
    let k = usize::from(a.particles) * usize::from(a.output_dim);
    let b = assemble(
        &pre(),
        &header(a, &[(SECTION_ALEATORIC, k * 4)]),
        &floats(k, 0.5),
        false,
    );
    assert_eq!(
        ModelImage::parse(&b).err(),
        Some(ImageError::MissingSection {
            kind: SECTION_ENSEMBLE
        })
    );
    let b = assemble(
        &pre(),
        &header(a, &[(SECTION_ENSEMBLE, n * 4), (SECTION_ENSEMBLE, n * 4)]),
        &floats(2 * n, 0.1),
        false,
    );
    assert_eq!(
        ModelImage::parse(&b).err(),
        Some(ImageError::DuplicateSection {
            kind: SECTION_ENSEMBLE
        })
    );
    let b = assemble(
        &pre(),
        &header(a, &[(SECTION_ENSEMBLE, n * 4), (SECTION_ACTOR, 8)]),
        &[floats(n, 0.1), floats(2, 0.0)].concat(),
        false,
    );
    assert_eq!(
        ModelImage::parse(&b).err(),
        Some(ImageError::UnsupportedSection {
            kind: SECTION_ACTOR
        })
    );
}

#[test]
fn non_finite_and_non_positive_values() {
    let a = small_arch();
    let n = ens_len(&a);
    let k = usize::from(a.particles) * usize::from(a.output_dim);
    let mut payload = floats(n, 0.1);
    payload[4 * 7..4 * 8].copy_from_slice(&f32::NAN.to_le_bytes());
    let b = assemble(
        &pre(),
        &header(a, &[(SECTION_ENSEMBLE, n * 4)]),
        &payload,
        false,
    );
    assert_eq!(
        ModelImage::parse(&b).err(),
        Some(ImageError::NonFinite {
            kind: SECTION_ENSEMBLE,
            index: 7
        })
    );
    let mut ale = floats(k, 0.5);
    ale[4..8].copy_from_slice(&0.0f32.to_le_bytes());
    let b = assemble(
        &pre(),
        &header(a, &[(SECTION_ENSEMBLE, n * 4), (SECTION_ALEATORIC, k * 4)]),
        &[floats(n, 0.1), ale].concat(),
        false,
    );
    assert_eq!(
        ModelImage::parse(&b).err(),
        Some(ImageError::NonPositiveStd { index: 1 })
    );
}

#[test]
fn encoder_refuses_actor_parts_of_the_wrong_lengths() {
    let a = small_arch();
    let actor = small_actor();
    let norm = pacoh_core::NormStats::identity(3, 2);
    let w = vec![0.1; ens_len(&a)];
    let good = vec![0.1; actor.params()];
    let short = vec![0.1; actor.params() - 1];
    // the same total number of values, split wrongly: refused, not shifted
    for (weights, low, high) in [
        (&short[..], &[-1.0f32, -1.0][..], &[1.0f32][..]),
        (&good[..], &[][..], &[1.0, 1.0][..]),
    ] {
        let c = pacoh_core::ImageContents {
            arch: &a,
            norm: &norm,
            weights: &w,
            aleatoric_std: None,
            actor: Some(pacoh_core::ActorContents {
                arch: &actor,
                weights,
                low,
                high,
            }),
            grbal: None,
            quant: None,
            target: None,
        };
        assert_eq!(c.encoded_len().err(), Some(ImageError::SizeMismatch));
    }
}

#[test]
fn encoder_refuses_what_the_decoder_would() {
    let a = small_arch();
    let norm = pacoh_core::NormStats::identity(3, 2);
    let w = vec![f32::NAN; ens_len(&a)];
    let c = pacoh_core::ImageContents {
        arch: &a,
        norm: &norm,
        weights: &w,
        aleatoric_std: None,
        actor: None,
        grbal: None,
        quant: None,
        target: None,
    };
    let mut buf = vec![0u8; c.encoded_len().unwrap()];
    assert!(matches!(
        c.encode(&mut buf),
        Err(ImageError::NonFinite { .. })
    ));
    let w = vec![0.0; ens_len(&a)];
    let c = pacoh_core::ImageContents { weights: &w, ..c };
    let mut small = vec![0u8; 10];
    assert!(matches!(
        c.encode(&mut small),
        Err(ImageError::BufferTooSmall { .. })
    ));
}

#[test]
fn every_error_has_a_distinct_code_and_a_message() {
    let a = small_arch();
    let errs = [
        ImageError::BadMagic { found: [0; 4] },
        ImageError::UnsupportedVersion { found: 9 },
        ImageError::Truncated {
            needed: 2,
            available: 1,
        },
        ImageError::TrailingBytes { extra: 1 },
        ImageError::MalformedHeader,
        ImageError::CrcMismatch {
            stored: 1,
            computed: 2,
        },
        ImageError::InvalidArch(ArchError::OutOfRange),
        ImageError::ArchMismatch {
            expected: a,
            found: a,
        },
        ImageError::InvalidNormalization(NormError::Length),
        ImageError::SizeMismatch,
        ImageError::MissingSection { kind: 1 },
        ImageError::DuplicateSection { kind: 1 },
        ImageError::UnsupportedSection { kind: 3 },
        ImageError::NonFinite { kind: 1, index: 0 },
        ImageError::NonPositiveStd { index: 0 },
        ImageError::InvalidActor,
        ImageError::InvalidGrbal,
        ImageError::InvalidQuant {
            particle: 0,
            error: pacoh_core::model::quant::QuantError::Activation,
        },
        ImageError::BufferTooSmall { needed: 1 },
    ];
    let codes: std::collections::HashSet<_> = errs.iter().map(|e| e.code()).collect();
    assert_eq!(codes.len(), errs.len());
    for e in errs {
        let msg = e.to_string();
        assert!(!msg.is_empty() && !msg.contains('\n'), "{msg}");
    }
}

fn one_particle(a: pacoh_core::Arch) -> pacoh_core::Arch {
    pacoh_core::Arch { particles: 1, ..a }
}

/// A version-3 image assembled by hand: `arch`'s ensemble and the given GrBAL section bytes.
fn grbal_by_hand(version: u16, arch: pacoh_core::Arch, section: &[u8]) -> Vec<u8> {
    let mut p = pre();
    p.version = version;
    let mut payload = floats(ens_len(&arch), 0.1);
    payload.extend_from_slice(section);
    assemble(
        &p,
        &header(
            arch,
            &[
                (SECTION_ENSEMBLE, ens_len(&arch) * 4),
                (SECTION_GRBAL, section.len()),
            ],
        ),
        &payload,
        false,
    )
}

#[test]
fn grbal_images_round_trip_as_version_3() {
    let b = valid_grbal_image(&car_arch(), 0.003, 32);
    let img = ModelImage::parse(&b).unwrap();
    assert_eq!(img.version(), FORMAT_VERSION_GRBAL);
    assert_eq!(
        img.grbal(),
        Some(GrbalSpec {
            inner_lr: 0.003,
            window: 32
        })
    );
    assert_eq!(img.arch().particles, 1);
    assert_eq!(
        img.ensemble_weights().len(),
        car_arch().params_per_particle()
    );
    assert!(img.actor().is_none());
    // By hand, the same bytes.
    let w: Vec<u8> = weights(car_arch().params_per_particle())
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    let mut payload = w;
    payload.extend(grbal_section(0.003, 32));
    let mut p = pre();
    p.version = FORMAT_VERSION_GRBAL;
    let a = one_particle(car_arch());
    let by_hand = assemble(
        &p,
        &header(
            a,
            &[
                (SECTION_ENSEMBLE, a.params_per_particle() * 4),
                (SECTION_GRBAL, 8),
            ],
        ),
        &payload,
        false,
    );
    assert_eq!(by_hand, b);
    // Ensemble images keep their versions.
    assert!(
        ModelImage::parse(&valid_image(&small_arch(), false))
            .unwrap()
            .grbal()
            .is_none()
    );
}

#[test]
fn grbal_sections_outside_version_3_and_bad_grbal_images_are_refused() {
    let a = one_particle(small_arch());
    let ok = grbal_section(0.01, 8);
    assert!(ModelImage::parse(&grbal_by_hand(3, a, &ok)).is_ok());
    // A GrBAL section in a version-1 image: what a version-1 decoder also says of it.
    assert_eq!(
        ModelImage::parse(&grbal_by_hand(1, a, &ok)).err(),
        Some(ImageError::UnsupportedSection {
            kind: SECTION_GRBAL
        })
    );
    // Version 3 without its section.
    let mut p = pre();
    p.version = 3;
    let no_section = assemble(
        &p,
        &header(a, &[(SECTION_ENSEMBLE, ens_len(&a) * 4)]),
        &floats(ens_len(&a), 0.1),
        false,
    );
    assert_eq!(
        ModelImage::parse(&no_section).err(),
        Some(ImageError::MissingSection {
            kind: SECTION_GRBAL
        })
    );
    // More than one network.
    assert_eq!(
        ModelImage::parse(&grbal_by_hand(3, small_arch(), &ok)).err(),
        Some(ImageError::InvalidGrbal)
    );
    for (lr, m) in [
        (0.0f32, 8u32),
        (-0.01, 8),
        (f32::NAN, 8),
        (f32::INFINITY, 8),
        (0.01, 0),
        (0.01, MAX_GRBAL_WINDOW + 1),
        (0.01, u32::MAX),
    ] {
        assert_eq!(
            ModelImage::parse(&grbal_by_hand(3, a, &grbal_section(lr, m))).err(),
            Some(ImageError::InvalidGrbal),
            "α {lr}, M {m}"
        );
    }
    assert_eq!(
        ModelImage::parse(&grbal_by_hand(3, a, &ok[..4])).err(),
        Some(ImageError::SizeMismatch)
    );
    let mut twice = ok.clone();
    twice.extend_from_slice(&ok);
    let mut p = pre();
    p.version = 3;
    let mut payload = floats(ens_len(&a), 0.1);
    payload.extend_from_slice(&twice);
    let dup = assemble(
        &p,
        &header(
            a,
            &[
                (SECTION_ENSEMBLE, ens_len(&a) * 4),
                (SECTION_GRBAL, 8),
                (SECTION_GRBAL, 8),
            ],
        ),
        &payload,
        false,
    );
    assert_eq!(
        ModelImage::parse(&dup).err(),
        Some(ImageError::DuplicateSection {
            kind: SECTION_GRBAL
        })
    );
}

#[test]
fn a_grbal_image_carries_no_actor() {
    // version 3 with an actor section after its GrBAL section: refused, never parsed as either
    let a = one_particle(small_arch());
    let mut p = pre();
    p.version = 3;
    let mut payload = floats(ens_len(&a), 0.1);
    payload.extend(grbal_section(0.01, 8));
    payload.extend(floats(16, 0.1));
    let with_actor = assemble(
        &p,
        &header(
            a,
            &[
                (SECTION_ENSEMBLE, ens_len(&a) * 4),
                (SECTION_GRBAL, 8),
                (SECTION_ACTOR, 64),
            ],
        ),
        &payload,
        false,
    );
    assert_eq!(
        ModelImage::parse(&with_actor).err(),
        Some(ImageError::UnsupportedSection {
            kind: SECTION_ACTOR
        })
    );
}

#[test]
fn the_encoder_refuses_bad_grbal_contents() {
    let norm = pacoh_core::NormStats::identity(3, 2);
    let one = one_particle(small_arch());
    let w1 = weights(one.params_per_particle());
    let many = small_arch();
    let w = weights(ens_len(&many));
    let actor = small_actor();
    let aw = weights(actor.params());
    let good = GrbalSpec {
        inner_lr: 0.1,
        window: 4,
    };
    let cases: [(pacoh_core::Arch, &[f32], GrbalSpec, bool); 4] = [
        (many, &w, good, false),
        (
            one,
            &w1,
            GrbalSpec {
                inner_lr: 0.0,
                ..good
            },
            false,
        ),
        (one, &w1, GrbalSpec { window: 0, ..good }, false),
        (one, &w1, good, true),
    ];
    for (arch, weights, grbal, with_actor) in cases {
        let c = pacoh_core::ImageContents {
            arch: &arch,
            norm: &norm,
            weights,
            aleatoric_std: None,
            actor: with_actor.then_some(pacoh_core::ActorContents {
                arch: &actor,
                weights: &aw,
                low: &[-1.0],
                high: &[1.0],
            }),
            grbal: Some(grbal),
            quant: None,
            target: None,
        };
        assert_eq!(
            c.encoded_len().err(),
            Some(ImageError::InvalidGrbal),
            "{grbal:?}"
        );
    }
}

#[test]
fn a_car_firmware_takes_grbal_images_of_its_network_and_refuses_others() {
    let car = car_arch();
    let b = valid_grbal_image(&car, 0.003, 32);
    assert!(ModelImage::parse_for(&b, &car).is_ok());
    let wide = pacoh_core::device::presets::PRESETS[1].arch(car.activation);
    let other = valid_grbal_image(&wide, 0.003, 32);
    assert_eq!(
        ModelImage::parse_for(&other, &car).err(),
        Some(ImageError::ArchMismatch {
            expected: one_particle(car),
            found: one_particle(wide)
        })
    );
}

/// The car 2×32 ensemble of `valid_image` and its integer copy (interval ranges for inputs within ±4).
fn integer_parts() -> (Vec<f32>, Vec<u8>) {
    use pacoh_core::model::quant::{QuantNet, interval_ranges, quantise};
    let a = car_arch();
    let w = weights(ens_len(&a));
    let len = QuantNet::<8, 32, 2, 6>::LEN;
    let mut q = vec![0u8; 9 * len];
    let per = a.params_per_particle();
    for (p, dst) in q.chunks_mut(len).enumerate() {
        let bytes: Vec<u8> = w[p * per..(p + 1) * per]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let net = pacoh_core::model::mlp::MlpParams::<8, 32, 2, 6>::new(
            pacoh_core::model::weights::F32Slice::new(&bytes),
        )
        .unwrap();
        let mut r = [0.0f32; 3];
        interval_ranges(&net, 4.0, &mut r).unwrap();
        quantise(&net, pacoh_core::Activation::Relu, &r, dst).unwrap();
    }
    (w, q)
}

fn integer_image(arch: &pacoh_core::Arch, w: &[f32], q: &[u8]) -> Result<Vec<u8>, ImageError> {
    car_image(arch, w, Some(q), None)
}

/// A car image of `arch` with weights `w`, its integer copy `quant` and target code `target`, if given.
fn car_image(
    arch: &pacoh_core::Arch,
    w: &[f32],
    quant: Option<&[u8]>,
    target: Option<u32>,
) -> Result<Vec<u8>, ImageError> {
    let norm = pacoh_core::NormStats::identity(8, 6);
    let c = pacoh_core::ImageContents {
        arch,
        norm: &norm,
        weights: w,
        aleatoric_std: None,
        actor: None,
        grbal: None,
        quant,
        target,
    };
    let mut buf = vec![0u8; c.encoded_len()?];
    c.encode(&mut buf)?;
    Ok(buf)
}

#[test]
fn integer_images_are_version_4_and_their_integer_copy_is_checked() {
    let a = car_arch();
    let (w, q) = integer_parts();
    let img = integer_image(&a, &w, &q).unwrap();
    let m = ModelImage::parse(&img).unwrap();
    assert_eq!(m.version(), 4);
    assert_eq!(m.quant(), Some(&q[..]));
    // The integer ensemble binds and predicts close to the f32 one.
    let e = Car2x32::from_image(&m).unwrap();
    let qe = pacoh_core::device::presets::QuantCarEnsemble::<32>::from_image(&m).unwrap();
    let x = [0.3f32, -0.2, 0.1, 0.5, 0.0, -0.4, 0.2, -0.1];
    let (mut pf, mut pq) = (
        pacoh_core::Prediction::default(),
        pacoh_core::Prediction::default(),
    );
    e.predict(&x, &mut pacoh_core::EnsembleScratch::new(), &mut pf);
    qe.predict::<pacoh_core::model::quant::Portable>(&x, &mut [[0.0; 6]; 9], &mut pq);
    for d in 0..6 {
        assert!((pf.mean[d] - pq.mean[d]).abs() < 0.05, "{pf:?} {pq:?}");
    }
    assert_ne!(pf.mean, pq.mean);
    // The f32 ensemble's image has no integer copy to bind.
    let plain = valid_image(&a, false);
    assert_eq!(
        pacoh_core::device::presets::QuantCarEnsemble::<32>::from_image(
            &ModelImage::parse(&plain).unwrap()
        )
        .err(),
        Some(ImageError::MissingSection {
            kind: SECTION_QUANT
        })
    );
    // A tanh model has no integer copy.
    let tanh = pacoh_core::Arch {
        activation: pacoh_core::Activation::Tanh,
        ..a
    };
    assert!(matches!(
        integer_image(&tanh, &w, &q),
        Err(ImageError::InvalidQuant { particle: 0, .. })
    ));
    // A wrong length, and a particle whose bytes could wrap an accumulator (its first layer's X raised
    // to the 16-bit maximum), are refused.
    assert_eq!(
        integer_image(&a, &w, &q[..q.len() - 4]).err(),
        Some(ImageError::SizeMismatch)
    );
    let mut bad = q.clone();
    let third = 2 * pacoh_core::model::quant::QuantNet::<8, 32, 2, 6>::LEN;
    bad[third + 4..third + 8].copy_from_slice(&32_767i32.to_le_bytes());
    assert!(matches!(
        integer_image(&a, &w, &bad),
        Err(ImageError::InvalidQuant {
            particle: 2,
            error: pacoh_core::model::quant::QuantError::Overflow { layer: 0, .. }
        })
    ));
    // An integer section inside a version-1 image is refused.
    let mut v1 = img.clone();
    let at = v1.windows(2).position(|p| p == [b'P', b'C']).unwrap() + 4;
    assert_eq!(v1[at], 4);
    v1[at] = 1;
    fix_crc(&mut v1);
    assert_eq!(
        ModelImage::parse(&v1).err(),
        Some(ImageError::UnsupportedSection {
            kind: SECTION_QUANT
        })
    );
}

#[test]
fn an_image_may_name_its_target_once_and_the_device_refuses_another() {
    use pacoh_core::device::firmware::{DeviceConfig, TARGET_CODE};
    use pacoh_core::device::presets::McuTarget;
    let a = car_arch();
    let w = weights(ens_len(&a));
    let encode = |target: Option<u32>| car_image(&a, &w, None, target);
    let m7 = encode(Some(McuTarget::CortexM7.code())).unwrap();
    let img = ModelImage::parse(&m7).unwrap();
    assert_eq!(img.target(), Some(2));
    assert_eq!(img.version(), 1);
    assert_eq!(McuTarget::by_code(2), Some(McuTarget::CortexM7));
    assert_eq!(encode(Some(0)).err(), Some(ImageError::SizeMismatch));
    let cfg = |target: Option<McuTarget>| DeviceConfig {
        obs_dim: 6,
        action_dim: 2,
        expected_arch: None,
        control_period_us: 33_333,
        grbal_window: 0,
        target: target.map(McuTarget::code),
    };
    assert_eq!(
        cfg(Some(McuTarget::CortexM4F)).refusal(&img, 64),
        Some(TARGET_CODE)
    );
    assert_eq!(cfg(Some(McuTarget::CortexM7)).refusal(&img, 64), None);
    assert_eq!(cfg(None).refusal(&img, 64), None);
    let plain = encode(None).unwrap();
    let plain = ModelImage::parse(&plain).unwrap();
    assert_eq!(plain.target(), None);
    assert_eq!(cfg(Some(McuTarget::CortexM4F)).refusal(&plain, 64), None);
    // Twice, or of another length, is refused.
    let p = pre();
    let n = ens_len(&a);
    let mut payload = floats(n, 0.1);
    payload.extend(2u32.to_le_bytes());
    payload.extend(2u32.to_le_bytes());
    let b = assemble(
        &p,
        &header(
            a,
            &[
                (SECTION_ENSEMBLE, n * 4),
                (pacoh_core::image::format::SECTION_TARGET, 4),
                (pacoh_core::image::format::SECTION_TARGET, 4),
            ],
        ),
        &payload,
        false,
    );
    assert_eq!(
        ModelImage::parse(&b).err(),
        Some(ImageError::DuplicateSection {
            kind: pacoh_core::image::format::SECTION_TARGET
        })
    );
    let b = assemble(
        &p,
        &header(
            a,
            &[
                (SECTION_ENSEMBLE, n * 4),
                (pacoh_core::image::format::SECTION_TARGET, 8),
            ],
        ),
        &payload,
        false,
    );
    assert_eq!(ModelImage::parse(&b).err(), Some(ImageError::SizeMismatch));
}
