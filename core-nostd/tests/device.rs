//! The car side of the protocol, end to end through frames: flashing with power loss at every step, boot
//! fallback, resends, bad frames, log pulls with overflow, and a device that never panics on any bytes.

mod common;

use common::{car_arch, small_arch, valid_grbal_image, valid_image};
use pacoh_core::device::firmware::{Device, DeviceConfig};
use pacoh_core::device::flash::{RamFlash, Slot};
use pacoh_core::image::format::IMAGE_CRC;
use pacoh_core::link::protocol::{
    FrameReader, MAX_CHUNK, MAX_FRAME, MAX_WIRE, PolicyKind, Refusal, Request, Response,
    decode_frame, encode_frame,
};
use proptest::prelude::*;

type Car = Device<RamFlash<[u8; 8192]>, 64>;

fn cfg() -> DeviceConfig {
    DeviceConfig {
        obs_dim: 2,
        action_dim: 1,
        expected_arch: Some(small_arch()),
        control_period_us: 33_333,
        grbal_window: 0,
        target: None,
    }
}

fn boot(flash: RamFlash<[u8; 8192]>) -> Car {
    Device::boot(flash, cfg())
}

/// The wire bytes of a request.
fn wire(seq: u32, req: &Request<'_>) -> Vec<u8> {
    let mut scratch = [0u8; MAX_FRAME];
    let mut w = [0u8; MAX_WIRE];
    let n = encode_frame(seq, req, &mut scratch, &mut w).unwrap();
    w[..n].to_vec()
}

/// Feeds bytes to the car; returns every answer, decoded.
fn feed(car: &mut Car, bytes: &[u8]) -> Vec<(u32, Response)> {
    let mut reader = FrameReader::new();
    let mut out = Vec::new();
    let mut answers = Vec::new();
    for &b in bytes {
        if let Some(frame) = reader.push(b) {
            answers.push(car.on_frame(frame).to_vec());
        }
    }
    for a in answers {
        let mut r = FrameReader::new();
        for &b in &a {
            if let Some(f) = r.push(b) {
                out.push(decode_frame::<Response>(f.unwrap()).unwrap());
            }
        }
    }
    out
}

fn ask(car: &mut Car, seq: u32, req: &Request<'_>) -> Response {
    let mut got = feed(car, &wire(seq, req));
    assert_eq!(got.len(), 1);
    let (s, r) = got.remove(0);
    assert_eq!(s, seq);
    r
}

/// Flashes `image` fully and activates it; panics on any refusal.
fn flash_ok(car: &mut Car, image: &[u8], seq: &mut u32) {
    for r in flash_requests(image) {
        *seq += 1;
        assert_eq!(ask(car, *seq, &r), Response::Ack, "{r:?}");
    }
}

fn flash_requests(image: &[u8]) -> Vec<Request<'_>> {
    let mut v = vec![Request::FlashBegin {
        len: image.len() as u32,
        crc: IMAGE_CRC.checksum(image),
    }];
    for (i, c) in image.chunks(MAX_CHUNK).enumerate() {
        v.push(Request::FlashChunk {
            offset: (i * MAX_CHUNK) as u32,
            data: c,
        });
    }
    v.push(Request::FlashCommit);
    v.push(Request::Activate);
    v
}

/// A second valid image of the same architecture, different weights.
fn other_image() -> Vec<u8> {
    let mut img = valid_image(&small_arch(), true);
    // The aleatoric stds are the last floats before the CRC: change one (still positive) and fix the CRC.
    let n = img.len();
    img[n - 8..n - 4].copy_from_slice(&0.25f32.to_le_bytes());
    common::fix_crc(&mut img);
    img
}

#[test]
fn flash_activate_and_alternate_slots() {
    let mut car = boot(RamFlash::erased());
    let Response::Status(st) = ask(&mut car, 1, &Request::Status) else {
        panic!()
    };
    assert_eq!(st.active_slot, None);
    let a = valid_image(&small_arch(), false);
    let b = other_image();
    let mut seq = 1;
    flash_ok(&mut car, &a, &mut seq);
    assert_eq!(car.active_slot(), Some(Slot::A));
    flash_ok(&mut car, &b, &mut seq);
    assert_eq!(car.active_slot(), Some(Slot::B));
    assert_eq!(
        car.active_image().unwrap().crc(),
        IMAGE_CRC.checksum(&b[..b.len() - 4])
    );
    flash_ok(&mut car, &a, &mut seq);
    assert_eq!(car.active_slot(), Some(Slot::A));
    let st = car.status();
    assert_eq!((st.slots[0].generation, st.slots[1].generation), (3, 2));
    // A reboot picks the same slot.
    let car = boot(car.into_flash());
    assert_eq!(car.active_slot(), Some(Slot::A));
}

/// A car running `old`, its flash, the CRC of `old`, and the number of flash operations of flashing `new`
/// (erase, one program per chunk, the trailer).
fn flashed_base(old: &[u8], new: &[u8]) -> (RamFlash<[u8; 8192]>, u32, usize) {
    let mut car = boot(RamFlash::erased());
    let mut seq = 0;
    flash_ok(&mut car, old, &mut seq);
    let old_crc = car.active_image().unwrap().crc();
    (
        car.into_flash(),
        old_crc,
        1 + new.len().div_ceil(MAX_CHUNK) + 1,
    )
}

/// Flashes `new` over `base` with the power failing at flash operation `k` (after `torn` bytes of it, if it
/// programs), then powers up again: the car that boots. Every answer is an Ack until the fault's
/// `FlashFault`.
fn flash_with_power_loss(base: &RamFlash<[u8; 8192]>, new: &[u8], k: usize, torn: usize) -> Car {
    let mut flash = base.clone();
    flash.ops_until_power_loss = Some(k as u32);
    flash.torn_bytes = torn;
    let mut car = boot(flash);
    let mut s = 100;
    for r in flash_requests(new) {
        s += 1;
        match ask(&mut car, s, &r) {
            Response::Ack => {}
            Response::Refused(Refusal::FlashFault) => break,
            other => panic!("op {k}: {other:?}"),
        }
    }
    let mut flash = car.into_flash();
    flash.ops_until_power_loss = None;
    boot(flash)
}

#[test]
fn power_loss_at_every_flash_operation_keeps_the_previous_image() {
    let new = other_image();
    let (base, old_crc, ops) = flashed_base(&valid_image(&small_arch(), false), &new);
    for k in 0..=ops {
        let car = flash_with_power_loss(&base, &new, k, 0);
        let crc = car.active_image().expect("a bootable image").crc();
        if k < ops {
            assert_eq!(
                crc, old_crc,
                "power lost at operation {k}: the old image must boot"
            );
            assert_eq!(car.active_slot(), Some(Slot::A));
        } else {
            assert_ne!(crc, old_crc, "all operations done: the new image boots");
        }
    }
}

#[test]
fn a_torn_write_at_any_point_keeps_the_previous_image() {
    // Power fails in the middle of a program operation (chunks and the trailer), after any number of its
    // bytes: the slot being written never validates, the old image boots.
    let new = other_image();
    let (base, old_crc, ops) = flashed_base(&valid_image(&small_arch(), false), &new);
    for k in 1..ops {
        for torn in [1usize, 5, 11, 15, 100, MAX_CHUNK - 1] {
            // A "torn" trailer write of all its 16 bytes is a complete one (the new image then boots).
            if k == ops - 1 && torn >= pacoh_core::device::flash::TRAILER_LEN {
                continue;
            }
            let car = flash_with_power_loss(&base, &new, k, torn);
            assert_eq!(
                car.active_image().unwrap().crc(),
                old_crc,
                "op {k}, {torn} bytes"
            );
        }
    }
}

#[test]
fn a_corrupted_newest_slot_falls_back_to_the_other() {
    let mut car = boot(RamFlash::erased());
    let mut seq = 0;
    flash_ok(&mut car, &valid_image(&small_arch(), false), &mut seq);
    flash_ok(&mut car, &other_image(), &mut seq);
    assert_eq!(car.active_slot(), Some(Slot::B));
    let mut flash = car.into_flash();
    flash.raw_mut(Slot::B)[100] ^= 0x04;
    let car = boot(flash);
    assert_eq!(car.active_slot(), Some(Slot::A));
    assert!(!car.status().slots[1].valid);
}

#[test]
fn bad_transfers_are_refused_and_change_nothing() {
    let img = valid_image(&small_arch(), false);
    let mut car = boot(RamFlash::erased());
    let mut seq = 0;
    flash_ok(&mut car, &img, &mut seq);
    let before = car.status();
    // Wrong announced CRC.
    let crc = IMAGE_CRC.checksum(&img) ^ 1;
    assert_eq!(
        ask(
            &mut car,
            50,
            &Request::FlashBegin {
                len: img.len() as u32,
                crc
            }
        ),
        Response::Ack
    );
    assert_eq!(
        ask(
            &mut car,
            51,
            &Request::FlashChunk {
                offset: 4,
                data: &img[4..8]
            }
        ),
        Response::Refused(Refusal::BadOffset { expected: 0 })
    );
    for (i, c) in img.chunks(MAX_CHUNK).enumerate() {
        let r = Request::FlashChunk {
            offset: (i * MAX_CHUNK) as u32,
            data: c,
        };
        assert_eq!(ask(&mut car, 60 + i as u32, &r), Response::Ack);
    }
    assert!(matches!(
        ask(&mut car, 70, &Request::FlashCommit),
        Response::Refused(Refusal::CrcMismatch { .. })
    ));
    assert_eq!(
        ask(&mut car, 71, &Request::FlashCommit),
        Response::Refused(Refusal::NotFlashing)
    );
    // An image for another architecture.
    let car_img = valid_image(&car_arch(), false);
    assert!(matches!(
        ask(
            &mut car,
            72,
            &Request::FlashBegin {
                len: car_img.len() as u32,
                crc: 0
            }
        ),
        Response::Refused(Refusal::TooLong { .. })
    ));
    let wrong = valid_image(
        &pacoh_core::Arch {
            width: 4,
            ..small_arch()
        },
        false,
    );
    for (i, r) in flash_requests(&wrong).iter().enumerate() {
        let got = ask(&mut car, 80 + i as u32, r);
        if matches!(r, Request::FlashCommit) {
            let Response::Refused(Refusal::ImageRejected { code }) = got else {
                panic!("{got:?}")
            };
            assert_eq!(code.as_str(), "arch-mismatch");
        }
    }
    assert_eq!(car.status().active_slot, before.active_slot);
    assert_eq!(car.status().slots[0], before.slots[0]);
    // Flashing waits for the episode to end.
    ask(
        &mut car,
        90,
        &Request::StartEpisode {
            policy: PolicyKind::Zero,
            seed: 0,
            max_steps: 5,
        },
    );
    assert_eq!(
        ask(&mut car, 91, &Request::FlashBegin { len: 10, crc: 0 }),
        Response::Refused(Refusal::Busy)
    );
}

#[test]
fn a_resent_frame_is_answered_again_not_carried_out_twice() {
    let img = valid_image(&small_arch(), false);
    let mut car = boot(RamFlash::erased());
    ask(
        &mut car,
        1,
        &Request::FlashBegin {
            len: img.len() as u32,
            crc: IMAGE_CRC.checksum(&img),
        },
    );
    let chunk = wire(
        2,
        &Request::FlashChunk {
            offset: 0,
            data: &img[..MAX_CHUNK],
        },
    );
    // The same frame three times (answers lost twice): acknowledged three times, written once.
    let mut twice = chunk.clone();
    twice.extend(&chunk);
    twice.extend(&chunk);
    let answers = feed(&mut car, &twice);
    assert_eq!(answers, vec![(2, Response::Ack); 3]);
    let next = Request::FlashChunk {
        offset: MAX_CHUNK as u32,
        data: &img[MAX_CHUNK..],
    };
    assert_eq!(ask(&mut car, 3, &next), Response::Ack);
    assert_eq!(ask(&mut car, 4, &Request::FlashCommit), Response::Ack);
    // A corrupted frame in between does not make the car forget its last answer.
    let start = wire(
        5,
        &Request::StartEpisode {
            policy: PolicyKind::Zero,
            seed: 1,
            max_steps: 9,
        },
    );
    let mut bad = start.clone();
    bad[3] ^= 0x40;
    let mut stream = start.clone();
    stream.extend(&bad);
    stream.extend(&start);
    let answers = feed(&mut car, &stream);
    assert_eq!(answers[0], (5, Response::Ack));
    assert_eq!(answers[1], (u32::MAX, Response::Refused(Refusal::BadFrame)));
    assert_eq!(
        answers[2],
        (5, Response::Ack),
        "the resend is not a second start (Busy)"
    );
}

#[test]
fn logs_pull_completely_and_report_overflow() {
    let mut car = boot(RamFlash::erased());
    let run = |car: &mut Car, steps: usize, seed: u64| {
        car.start_episode(
            PolicyKind::Random {
                beta: 2.0,
                scale: 0.5,
            },
            seed,
            1000,
        )
        .unwrap();
        let mut obs = [0.0f32; 2];
        for t in 0..steps {
            let last = t + 1 == steps;
            let a = car.control_step(&obs, last).unwrap();
            if let Some(a) = a {
                assert!(a.iter().all(|v| (-1.0..=1.0).contains(v)));
                obs = [obs[0] + a[0], t as f32];
            }
        }
    };
    run(&mut car, 41, 3); // 40 transitions
    // Pull everything, batch by batch, and release.
    let mut got = Vec::new();
    let mut from = 0;
    loop {
        let Response::Logs(b) = ask(
            &mut car,
            from + 1,
            &Request::PullLogs {
                from_seq: from,
                max: 8,
            },
        ) else {
            panic!()
        };
        assert_eq!(b.oldest_seq, 0);
        if b.records.is_empty() {
            break;
        }
        from = b.records.last().unwrap().seq + 1;
        got.extend(b.records);
    }
    assert_eq!(got.len(), 40);
    assert!(got.windows(2).all(|w| w[1].seq == w[0].seq + 1));
    assert!(
        got.windows(2).all(|w| w[1].obs == w[0].next_obs),
        "transitions chain"
    );
    assert!(got.last().unwrap().done && got.iter().filter(|t| t.done).count() == 1);
    assert_eq!(
        ask(&mut car, 200, &Request::ReleaseLogs { upto_seq: from }),
        Response::Ack
    );
    assert_eq!(car.log().len(), 0);
    assert_eq!(
        ask(&mut car, 201, &Request::ReleaseLogs { upto_seq: from + 1 }),
        Response::Refused(Refusal::BadRequest)
    );
    // Overflow: 100 more transitions into a ring of 64 → the 36 oldest are lost, and that shows.
    run(&mut car, 101, 4);
    let Response::Logs(b) = ask(
        &mut car,
        300,
        &Request::PullLogs {
            from_seq: from,
            max: 8,
        },
    ) else {
        panic!()
    };
    assert_eq!(b.dropped, 36);
    assert_eq!(b.oldest_seq, from + 36);
    assert_eq!(b.records[0].seq, from + 36);
    assert_eq!(b.records[0].episode, 1);
}

#[test]
fn policies_are_seeded_and_bounded() {
    let actions = |policy, seed| {
        let mut car = boot(RamFlash::erased());
        car.start_episode(policy, seed, 300).unwrap();
        let mut v = Vec::new();
        while let Some(a) = car.control_step(&[0.0; 2], false).unwrap() {
            v.push(a);
        }
        v
    };
    let r = PolicyKind::Random {
        beta: 2.0,
        scale: 0.5,
    };
    let a = actions(r, 7);
    assert_eq!(a.len(), 300);
    assert_eq!(a, actions(r, 7));
    assert_ne!(a, actions(r, 8));
    let std = (a.iter().map(|x| x[0] * x[0]).sum::<f32>() / 300.0).sqrt();
    assert!((0.2..0.7).contains(&std), "noise std {std}");
    assert!(
        actions(PolicyKind::Zero, 1)
            .iter()
            .all(|x| x.iter().all(|&v| v == 0.0))
    );
    let s = actions(PolicyKind::Scripted, 1);
    assert!((s[10][0] - 0.8 * (std::f32::consts::TAU * 10.0 / 40.0).sin()).abs() < 1e-6);
    // Observations of the wrong size or non-finite are refused.
    let mut car = boot(RamFlash::erased());
    car.start_episode(PolicyKind::Zero, 0, 10).unwrap();
    assert_eq!(car.control_step(&[0.0; 3], false), Err(Refusal::BadRequest));
    assert_eq!(
        car.control_step(&[f32::NAN; 2], false),
        Err(Refusal::BadRequest)
    );
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: std::env::var("PACOH_FUZZ_CASES").ok().and_then(|s| s.parse().ok()).unwrap_or(256),
        ..ProptestConfig::default()
    })]

    /// Any byte stream — random bytes mixed with valid frames and mutated valid frames — is answered
    /// without a panic, and the car still works afterwards.
    #[test]
    fn the_car_never_panics_on_any_byte_stream(
        noise in proptest::collection::vec(any::<u8>(), 0..2000),
        picks in proptest::collection::vec((0usize..12, any::<u32>(), 0usize..64, any::<u8>()), 0..12),
    ) {
        let img = valid_image(&small_arch(), false);
        let reqs = {
            let mut v = flash_requests(&img);
            v.push(Request::Status);
            v.push(Request::StartEpisode { policy: PolicyKind::Random { beta: 1.0, scale: 2.0 }, seed: 1, max_steps: 3 });
            v.push(Request::ControlStep { obs: heapless::Vec::from_slice(&[1.0, 2.0, 3.0]).unwrap(), last: false });
            v.push(Request::PullLogs { from_seq: 0, max: 8 });
            v.push(Request::StopEpisode);
            v
        };
        let mut stream = noise.clone();
        for (i, seq, pos, flip) in picks {
            let mut w = wire(seq, &reqs[i % reqs.len()]);
            if flip % 3 == 0 {
                let p = pos % w.len();
                w[p] ^= flip;
            }
            stream.extend(w);
            stream.extend(&noise[..noise.len().min(pos)]);
        }
        let mut car = boot(RamFlash::erased());
        let _ = feed(&mut car, &stream);
        let _ = feed(&mut car, &[0]);
        let st = ask(&mut car, 0xBEEF, &Request::Status);
        prop_assert!(matches!(st, Response::Status(_)));
    }
}

#[test]
fn model_episodes_plan_on_the_active_image_or_are_refused() {
    use pacoh_core::device::presets::{COMPACT_PLAN, COMPACT_PLAN_STORAGE, CarPlanner};
    type BigCar = Device<RamFlash<[u8; 65536]>, 64>;
    let cfg = DeviceConfig {
        obs_dim: 6,
        action_dim: 2,
        expected_arch: None,
        control_period_us: 33_333,
        grbal_window: 0,
        target: None,
    };
    let mut car: Box<BigCar> = Box::new(Device::boot(RamFlash::erased(), cfg));
    let mut storage = vec![0.0f32; COMPACT_PLAN_STORAGE];
    let mut planner = CarPlanner::new(COMPACT_PLAN, &mut storage[..], 0).unwrap();
    let model = PolicyKind::Model { beta: 0.25 };
    // No image yet.
    assert_eq!(
        car.start_episode_with(model, 1, 3, &mut planner),
        Err(Refusal::NoModel)
    );
    let img = valid_image(&car_arch(), false);
    for r in flash_requests(&img) {
        assert_eq!(car.handle(&r), Response::Ack);
    }
    // A car without a planner refuses model episodes even with an image.
    assert_eq!(car.start_episode(model, 1, 3), Err(Refusal::NoModel));
    car.start_episode_with(model, 1, 3, &mut planner).unwrap();
    let state = [-1.04f32, -1.42, 1.5, 0.0, 0.0, 0.0];
    let a = car
        .control_step_with(&state, false, &mut planner)
        .unwrap()
        .unwrap();
    assert!(a.iter().all(|v| (-1.0..=1.0).contains(v)));
    // The same first action as a fresh planner reset with the episode's seed.
    let mut storage2 = vec![0.0f32; COMPACT_PLAN_STORAGE];
    let mut fresh = CarPlanner::new(COMPACT_PLAN, &mut storage2[..], 0).unwrap();
    use pacoh_core::device::firmware::ModelPolicy;
    fresh.reset(1);
    let mut b = [0.0f32; 2];
    let image = pacoh_core::ModelImage::parse(&img).unwrap();
    assert!(fresh.act(&image, &state, 0.25, Default::default(), &mut b));
    assert_eq!(a.as_slice(), &b);
}

#[test]
fn every_timed_plan_configuration_fits_the_compact_storage_and_plans() {
    use pacoh_core::control::icem::Icem;
    use pacoh_core::control::planning::Block;
    use pacoh_core::device::presets::{
        CAR_PLAN_DIM, COMPACT_PLAN, COMPACT_PLAN_STORAGE, Car2x32, PLAN_PROBE_STATE, TIMED_PLANS,
        car_plan_step,
    };
    assert_eq!(
        Icem::<Vec<f32>>::storage_len(&COMPACT_PLAN, CAR_PLAN_DIM),
        COMPACT_PLAN_STORAGE
    );
    let img = valid_image(&car_arch(), false);
    let image = pacoh_core::ModelImage::parse(&img).unwrap();
    let ens = Car2x32::from_image(&image).unwrap();
    let mut storage = vec![0.0f32; COMPACT_PLAN_STORAGE];
    assert_eq!(TIMED_PLANS[0], COMPACT_PLAN);
    // The firmware's own configuration is among the timed ones.
    assert!(TIMED_PLANS.contains(&pacoh_core::device::presets::DEVICE_PLAN));
    for cfg in TIMED_PLANS {
        assert!(Icem::<Vec<f32>>::storage_len(&cfg, CAR_PLAN_DIM) <= COMPACT_PLAN_STORAGE);
        let (a, forwards) =
            car_plan_step(cfg, Block::default(), &ens, &PLAN_PROBE_STATE, &mut storage).unwrap();
        assert!(a.iter().all(|v| (-1.0..=1.0).contains(v)));
        // At most every sequence of every iteration over the whole horizon (populations decay, terminated
        // rollouts stop early).
        assert!(forwards as usize <= cfg.population * cfg.horizon * cfg.iterations);
        assert!(forwards > 0);
    }
    // Too little storage is refused, not a panic.
    assert!(
        car_plan_step(
            COMPACT_PLAN,
            Block::default(),
            &ens,
            &PLAN_PROBE_STATE,
            &mut storage[..10]
        )
        .is_none()
    );
}

/// Wraps the car's planner and records, for every action, the sequence numbers of the window it saw.
struct Recording<'p> {
    inner: pacoh_core::device::presets::CarPlanner<&'p mut [f32]>,
    windows: Vec<Vec<u32>>,
    adapted: Vec<Vec<f32>>,
    grbal: Vec<f32>,
}

impl pacoh_core::device::firmware::ModelPolicy for Recording<'_> {
    fn accepts(&self, image: &pacoh_core::ModelImage<'_>) -> bool {
        self.inner.accepts(image)
    }
    fn reset(&mut self, seed: u64) {
        self.inner.reset(seed)
    }
    fn act(
        &mut self,
        image: &pacoh_core::ModelImage<'_>,
        obs: &[f32],
        beta: f32,
        recent: pacoh_core::link::log::Recent<'_>,
        out: &mut [f32],
    ) -> bool {
        let m = image.grbal().unwrap().window as usize;
        self.windows
            .push(recent.last(m).iter().map(|t| t.seq).collect());
        // θ' of this step, computed beside the planner with the same core step.
        let (w, _) =
            pacoh_core::device::grbal::adapt_car::<32>(image, recent, &mut self.grbal).unwrap();
        self.adapted.push(w.to_vec());
        self.inner.act(image, obs, beta, recent, out)
    }
}

#[test]
fn grbal_episodes_adapt_on_the_last_m_transitions_of_the_episode() {
    use pacoh_core::device::firmware::{GRBAL_WINDOW_CODE, ModelPolicy};
    use pacoh_core::device::grbal::grbal_storage_len;
    use pacoh_core::device::presets::{COMPACT_PLAN_STORAGE, CarPlanner, DEVICE_PLAN};
    type BigCar = Device<RamFlash<[u8; 65536]>, 64>;
    let cfg = DeviceConfig {
        obs_dim: 6,
        action_dim: 2,
        expected_arch: Some(car_arch()),
        control_period_us: 33_333,
        grbal_window: 64,
        target: None,
    };
    // A window within the ring but beyond the build's adaptation memory is refused at commit too.
    let mut lean: Box<BigCar> = Box::new(Device::boot(
        RamFlash::erased(),
        DeviceConfig {
            grbal_window: 8,
            target: None,
            ..cfg.clone()
        },
    ));
    let refused = |car: &mut BigCar, img: &[u8]| {
        flash_requests(img).iter().map(|r| car.handle(r)).any(|r| matches!(r,
            Response::Refused(Refusal::ImageRejected { code }) if code.as_str() == GRBAL_WINDOW_CODE))
    };
    assert!(refused(&mut lean, &valid_grbal_image(&car_arch(), 0.01, 9)));
    assert!(!refused(
        &mut lean,
        &valid_grbal_image(&car_arch(), 0.01, 8)
    ));
    let mut car: Box<BigCar> = Box::new(Device::boot(RamFlash::erased(), cfg));
    // A window larger than the 64-record ring is refused at commit, with its code; nothing is activated.
    let too_long = valid_grbal_image(&car_arch(), 0.01, 65);
    let answers: Vec<Response> = flash_requests(&too_long)
        .iter()
        .map(|r| car.handle(r))
        .collect();
    assert!(answers.iter().any(|r| matches!(r,
        Response::Refused(Refusal::ImageRejected { code }) if code.as_str() == GRBAL_WINDOW_CODE)));
    assert!(car.active_image().is_none());
    let img = valid_grbal_image(&car_arch(), 0.01, 3);
    for r in flash_requests(&img) {
        assert_eq!(car.handle(&r), Response::Ack);
    }
    // A build with less adaptation memory does not boot it (the commit's rule at boot too), the same flash
    // boots it again where it fits.
    let lean_cfg = DeviceConfig {
        grbal_window: 2,
        target: None,
        ..car.config().clone()
    };
    let full_cfg = car.config().clone();
    let lean: Box<BigCar> = Box::new(Device::boot(car.into_flash(), lean_cfg));
    assert!(lean.active_image().is_none());
    let mut car: Box<BigCar> = Box::new(Device::boot(lean.into_flash(), full_cfg));
    assert!(car.active_image().is_some());
    let mut storage = vec![0.0f32; COMPACT_PLAN_STORAGE];
    let model = PolicyKind::Model { beta: 0.0 };
    // A planner without GrBAL memory (or too little for M = 3) does not take the image.
    {
        let mut bare = CarPlanner::new(DEVICE_PLAN, &mut storage[..], 0).unwrap();
        assert_eq!(
            car.start_episode_with(model, 1, 3, &mut bare),
            Err(Refusal::NoModel)
        );
        let mut small = vec![0.0f32; grbal_storage_len(32, 2)];
        let mut short = CarPlanner::new(DEVICE_PLAN, &mut storage[..], 0)
            .unwrap()
            .with_grbal(&mut small[..]);
        assert_eq!(
            car.start_episode_with(model, 1, 3, &mut short),
            Err(Refusal::NoModel)
        );
    }
    let mut gstore = vec![0.0f32; grbal_storage_len(32, 3)];
    let mut planner = Recording {
        inner: CarPlanner::new(DEVICE_PLAN, &mut storage[..], 0)
            .unwrap()
            .with_grbal(&mut gstore[..]),
        windows: Vec::new(),
        adapted: Vec::new(),
        grbal: vec![0.0f32; grbal_storage_len(32, 3)],
    };
    let mut state = [-1.04f32, -1.42, 1.5, 0.0, 0.0, 0.0];
    let mut run = |car: &mut BigCar, planner: &mut Recording<'_>, steps: u32, seed: u64| {
        car.start_episode_with(model, seed, steps, planner).unwrap();
        while let Some(a) = car.control_step_with(&state, false, planner).unwrap() {
            state[0] += 0.1 * a[0];
            state[3] += 0.05 * a[1];
        }
    };
    run(&mut car, &mut planner, 2, 1);
    run(&mut car, &mut planner, 5, 2);
    // Episode 1 logged records 0, 1; episode 2 records 2..=6: each step sees at most 3 of its own episode.
    let want: Vec<Vec<u32>> = vec![
        vec![],
        vec![0],
        vec![],
        vec![2],
        vec![2, 3],
        vec![2, 3, 4],
        vec![3, 4, 5],
    ];
    assert_eq!(planner.windows, want);
    // Logs released while an episode runs keep the window its adaptation reads.
    car.start_episode_with(model, 3, 6, &mut planner).unwrap();
    for k in 0..6 {
        if k == 4 {
            let upto_seq = car.log().next_seq();
            assert_eq!(
                car.handle(&Request::ReleaseLogs { upto_seq }),
                Response::Ack
            );
        }
        car.control_step_with(&state, false, &mut planner).unwrap();
    }
    // episode 3 logged records 7..=12; the steps after the release still see three of them
    assert_eq!(planner.windows[12], vec![9, 10, 11]);
    // θ' = θ at an episode's first step; it moves once there is data.
    let image = pacoh_core::ModelImage::parse(&img).unwrap();
    let theta: Vec<f32> = image.ensemble_weights().iter().collect();
    assert_eq!(planner.adapted[2], theta);
    assert_ne!(planner.adapted[3], theta);
    assert_ne!(planner.adapted[5], planner.adapted[6]);
    // The device's actions are those of the planner on its own: a fresh planner reset with the seed, fed
    // the same windows, plans the same first two actions of episode 2.
    let mut s2 = vec![0.0f32; COMPACT_PLAN_STORAGE];
    let mut g2 = vec![0.0f32; grbal_storage_len(32, 3)];
    let mut fresh = CarPlanner::new(DEVICE_PLAN, &mut s2[..], 0)
        .unwrap()
        .with_grbal(&mut g2[..]);
    fresh.reset(2);
    let logged: Vec<_> = car.log().since(2).cloned().collect();
    assert_ne!(
        logged[0].obs.as_slice(),
        &[-1.04f32, -1.42, 1.5, 0.0, 0.0, 0.0]
    );
    let mut a = [0.0f32; 2];
    assert!(fresh.act(&image, &logged[0].obs, 0.0, Default::default(), &mut a));
    assert_eq!(logged[0].action.as_slice(), &a);
}
