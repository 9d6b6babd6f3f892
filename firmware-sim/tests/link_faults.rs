//! The serial link under faults: answers corrupted anywhere, requests lost. The host resends, the car never
//! acts twice, and what arrives is exactly what a clean link delivers — the same image active, the same
//! log records, none missing, none repeated — or the exchange fails with an error, never with wrong data.

use firmware_sim::plant::by_name;
use firmware_sim::vmcu::{Loopback, VirtualMcu, erased_flash};
use pacoh_core::link::client::{Link, LinkError};
use pacoh_core::link::log::Transition;
use pacoh_core::link::protocol::{PolicyKind, Request, Response};
use proptest::prelude::*;

/// A small valid image of the car's dimensions (the session's virtual MCU accepts any architecture).
fn image() -> Vec<u8> {
    use pacoh_core::{Activation, Arch, ImageContents, NormStats, Target};
    let arch = Arch {
        input_dim: 8,
        output_dim: 6,
        width: 16,
        depth: 2,
        activation: Activation::Tanh,
        particles: 3,
        target: Target::Delta,
    };
    let w: Vec<f32> = (0..3 * arch.params_per_particle())
        .map(|i| ((i * 31 % 97) as f32 - 48.0) / 100.0)
        .collect();
    let norm = NormStats::identity(8, 6);
    let c = ImageContents {
        arch: &arch,
        norm: &norm,
        weights: &w,
        aleatoric_std: None,
        actor: None,
        grbal: None,
        quant: None,
        target: None,
    };
    let mut buf = vec![0u8; c.encoded_len().unwrap()];
    c.encode(&mut buf).unwrap();
    buf
}

struct Outcome {
    active_crc: Option<u32>,
    records: Vec<Transition>,
    missing: u32,
    resends: u32,
    log_on_car: Vec<Transition>,
}

/// Flash, three episodes, pull everything: over a link with the given faults.
fn session(corrupt: Vec<(usize, u8)>, lose: Vec<usize>) -> Result<Outcome, LinkError> {
    let mcu = VirtualMcu::with_arch(
        by_name("car", Some("grippy-slick-0g-fast")).unwrap(),
        erased_flash(),
        None,
    );
    let mut lb = Loopback::new(mcu);
    lb.corrupt = corrupt;
    lb.lose_writes = lose;
    let mut link = Link::new(lb, 40_000);
    link.timeout = std::time::Duration::from_millis(1);
    link.retries = 8;
    link.flash(&image(), |_, _| {})?;
    for seed in 0..3 {
        let r = link.request(&Request::StartEpisode {
            policy: PolicyKind::Random {
                beta: 2.0,
                scale: 0.4,
            },
            seed,
            max_steps: 30,
        })?;
        assert_eq!(r, Response::Ack, "episode {seed}");
    }
    let pulled = link.pull_logs(0)?;
    let resends = link.stats.resends;
    let mcu = &link.stream_mut().mcu;
    Ok(Outcome {
        active_crc: mcu.device().active_image().map(|i| i.crc()),
        records: pulled.records,
        missing: pulled.missing,
        resends,
        log_on_car: mcu.device().log().since(0).cloned().collect(),
    })
}

#[test]
fn a_clean_link_needs_no_resend() {
    let o = session(vec![], vec![]).unwrap();
    assert_eq!(o.resends, 0);
    assert!(o.active_crc.is_some());
    assert!(!o.records.is_empty());
    assert_eq!(o.records, o.log_on_car);
}

#[test]
fn a_corrupted_answer_and_a_lost_request_are_resent() {
    let clean = session(vec![], vec![]).unwrap();
    // Byte 3 of the first answer (FlashBegin's Ack) flipped; the third write (the second chunk) lost; and a
    // byte deep in the log answers flipped.
    let o = session(vec![(3, 0x10), (1500, 0x01)], vec![2]).unwrap();
    assert!(o.resends >= 3, "{} resends", o.resends);
    assert_eq!(o.active_crc, clean.active_crc);
    assert_eq!(o.records, clean.records);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn faults_are_repaired_or_reported_never_hidden(
        corrupt in proptest::collection::vec((0usize..4000, 1u8..=255), 0..12),
        lose in proptest::collection::vec(0usize..60, 0..6),
    ) {
        let clean = session(vec![], vec![]).unwrap();
        let faulty = !corrupt.is_empty() || !lose.is_empty();
        match session(corrupt, lose) {
            Ok(o) => {
                prop_assert_eq!(o.active_crc, clean.active_crc);
                prop_assert_eq!(o.missing, 0);
                prop_assert_eq!(&o.records, &clean.records, "records differ from a clean link's");
                prop_assert_eq!(&o.records, &o.log_on_car);
                prop_assert!(o.records.windows(2).all(|w| w[1].seq == w[0].seq + 1));
                if !faulty {
                    prop_assert_eq!(o.resends, 0);
                }
            }
            // Giving up is allowed (too many faults in a row); wrong data is not.
            Err(LinkError::NoAnswer { .. }) => {}
            Err(e) => prop_assert!(false, "unexpected error {e}"),
        }
    }
}

/// A second image, other weights: the one the faulty session flashes over the first.
fn image_b() -> Vec<u8> {
    let mut a = image();
    // Flip the first weight's sign bit and recompute the CRC: a valid image of other weights.
    let img = pacoh_core::ModelImage::parse(&a).unwrap();
    let at = img.payload_offset() + 3;
    a[at] ^= 0x80;
    let n = a.len();
    let crc = pacoh_core::image::format::IMAGE_CRC.checksum(&a[..n - 4]);
    a[n - 4..].copy_from_slice(&crc.to_le_bytes());
    a
}

/// The faults of one session.
#[derive(Clone, Debug)]
struct Faults {
    corrupt: Vec<(usize, u8)>,
    lose: Vec<usize>,
    duplicate: Vec<usize>,
    delay: Vec<usize>,
    cut: Option<usize>,
}

/// What [`flash_over`] finds: the CRCs of images A and B, the active image's, the faulty part's outcome
/// (the records pulled), and the car's log.
type Flashed = (
    u32,
    u32,
    Option<u32>,
    Result<Vec<Transition>, LinkError>,
    Vec<Transition>,
);

/// Image A flashed over a clean link; then, over a link with `faults`, image B flashed, two episodes, all
/// records pulled. Returns the CRCs of A and B, the active image's afterwards, the outcome of the faulty
/// part (the records pulled) and the car's log.
fn flash_over(faults: Faults) -> Flashed {
    let mcu = VirtualMcu::with_arch(
        by_name("car", Some("default")).unwrap(),
        erased_flash(),
        None,
    );
    let mut link = Link::new(Loopback::new(mcu), 7);
    link.timeout = std::time::Duration::from_millis(1);
    link.retries = 6;
    let (a, b) = (image(), image_b());
    link.flash(&a, |_, _| {}).unwrap();
    let crc = |img: &[u8]| pacoh_core::ModelImage::parse(img).unwrap().crc();
    let lb = link.stream_mut();
    lb.restart_counts();
    lb.corrupt = faults.corrupt;
    lb.lose_writes = faults.lose;
    lb.duplicate = faults.duplicate;
    lb.delay_reads = faults.delay;
    lb.cut_after_writes = faults.cut;
    let outcome = (|| {
        link.flash(&b, |_, _| {})?;
        for seed in 0..2 {
            let r = link.request(&Request::StartEpisode {
                policy: PolicyKind::Zero,
                seed,
                max_steps: 20,
            })?;
            assert!(matches!(r, Response::Ack | Response::Refused(_)), "{r:?}");
        }
        Ok(link.pull_logs(0)?.records)
    })();
    let mcu = &link.stream_mut().mcu;
    let active = mcu.device().active_image().map(|i| i.crc());
    let log = mcu.device().log().since(0).cloned().collect();
    (crc(&a), crc(&b), active, outcome, log)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn a_cut_slow_duplicating_or_corrupting_link_never_activates_a_partial_image_nor_loses_records(
        corrupt in proptest::collection::vec((0usize..3000, 1u8..=255), 0..6),
        lose in proptest::collection::vec(0usize..40, 0..4),
        duplicate in proptest::collection::vec(0usize..3000, 0..6),
        delay in proptest::collection::vec(0usize..400, 0..20),
        cut in proptest::option::weighted(0.3, 0usize..40),
    ) {
        let (a, b, active, outcome, log) =
            flash_over(Faults { corrupt, lose, duplicate, delay, cut });
        // The car runs a committed image: the old one or the new one, never anything in between.
        prop_assert!(active == Some(a) || active == Some(b), "active {active:?}");
        match outcome {
            Ok(records) => {
                prop_assert_eq!(active, Some(b));
                // Every record the car holds, once each, in order.
                prop_assert_eq!(&records, &log);
                prop_assert!(records.windows(2).all(|w| w[1].seq == w[0].seq + 1));
            }
            // Giving up (a cut link, too many faults in a row) is allowed; wrong data is not.
            Err(LinkError::NoAnswer { .. } | LinkError::Io(_)) => {}
            Err(e) => prop_assert!(false, "unexpected error {e}"),
        }
    }
}
