//! PACOH-RL firmware for a Cortex-M4F, run under `qemu-system-arm -machine mps2-an386`, or (feature
//! `cortex-m7`, built with `-C target-cpu=cortex-m7`) for a Cortex-M7 under `-machine mps2-an500`: the
//! same memory map, the same code, each target's planner configuration (`presets::McuTarget`).
//!
//! What it does at boot:
//! 1. reads the model slot (`MODEL_SLOT`, filled by the host's flashing step — under QEMU by
//!    `-device loader,file=IMAGE,addr=0x000C0000`) and validates the image with `pacoh-core`'s decoder, for the
//!    one architecture this firmware is compiled for (the car's ensemble, 8 → 6, 9 particles, 2 hidden layers
//!    of 32, or 64 with feature `width64`);
//! 2. on any error prints `ERR <code> <message>` and exits with status 1 (an image that names another
//!    microcontroller target than this build's: `ERR target-mismatch`);
//! 3. otherwise runs the ensemble on the fixed probe inputs (`pacoh_core::device::probe`) and prints one
//!    `P k m … s … a …` line per probe (exact f32 bit patterns) for the host to compare with its own build;
//! 4. times the ensemble forward and one iCEM control step on it for each of `presets::TIMED_PLANS` (the
//!    compact configuration, then smaller ones) with SysTick (under `-icount shift=0` one tick is exactly 40
//!    instructions) and prints one `PLAN` line each and a `BENCH` line;
//! 5. if the image carries a SAC actor (a car actor, 2×32 or 2×64), prints its deterministic action on the
//!    probe observations (`ACT k a₀ a₁`, bit patterns) and times one policy step (`ACTOR` line); then exits
//!    with status 0.
//!
//! A GrBAL image (format version 3: one network of this firmware's shape, `pacoh_core::device::grbal`)
//! instead gets its adaptation timed on the last `M` of `GRBAL_PROBE_WINDOW` probe transitions (an image
//! with a longer window is refused: `ERR grbal-window`; `GRBAL` line: ticks, points, the CRC-32C of the
//! adapted weights), then one control step
//! (adapt + greedy plan) for each of `presets::TIMED_PLANS` (`GPLAN` lines, with the action's bits), and
//! the calibration (`BENCH` line without the ensemble's figures).
//!
//! A panic or a hard fault prints a line and exits QEMU with a failure status: it never hangs.
//!
//! With feature `serial-link` it instead serves the serial protocol on UART0 (see `link.rs`): the car's
//! firmware logic, for hardware-in-the-loop episodes driven from the host, planning with
//! its target's `presets::McuTarget::device_plan` (the configuration that fits its 30 Hz loop).
//!
//! After the heaviest work (the planner configurations) it prints the stack's high-water mark since boot
//! (`STACK` line; `stack.rs` paints the stack at boot); the serial-link build prints one whenever the mark
//! rises after an answered frame.
//!
//! This is the only place in the project with `unsafe` code besides MuJoCo's log handler: reading the model
//! slot as a byte slice (see `model_slot`), the `HardFault` handler signature that cortex-m-rt requires, in
//! `stack.rs` the painting and reading of the unused stack, and in `link.rs` the UART registers and the slot
//! memory.
#![no_std]
#![no_main]

use core::fmt::Write;

use cortex_m::peripheral::{SYST, syst::SystClkSource};
use cortex_m_rt::{ExceptionFrame, entry, exception};
use cortex_m_semihosting::{debug, hio};
use pacoh_core::control::planning::Block;
use pacoh_core::device::presets::McuTarget;
use pacoh_core::device::probe::{probe_input, write_report};
use pacoh_core::model::mlp::{MlpParams, MlpScratch};
use pacoh_core::{EnsembleScratch, ModelImage, Prediction};

mod dsp;
#[cfg(feature = "serial-link")]
mod link;
mod profile;
mod stack;

/// The one ensemble architecture this firmware is built for (`pacoh_core::device::presets`).
#[cfg(not(feature = "width64"))]
type CarEnsemble = pacoh_core::device::presets::Car2x32<'static>;
/// The one ensemble architecture this firmware is built for (`pacoh_core::device::presets`).
#[cfg(feature = "width64")]
type CarEnsemble = pacoh_core::device::presets::Car2x64<'static>;
/// Hidden width of [`CarEnsemble`].
const WIDTH: usize = if cfg!(feature = "width64") { 64 } else { 32 };
/// Inputs: car state (x, y, θ, v_x, v_y, ω) and action (steering, throttle).
const IN: usize = pacoh_core::device::presets::CAR_INPUT_DIM;
/// Outputs: the change of the state.
const OUT: usize = pacoh_core::device::presets::CAR_STATE_DIM;
/// Hidden layers.
const DEPTH: usize = pacoh_core::device::presets::CAR_DEPTH;

/// Start of the model slot (must match `memory.x` and the host's loader address).
const MODEL_SLOT: usize = 0x000C_0000;
/// Size of the model slot.
const MODEL_SLOT_LEN: usize = 256 * 1024;
/// Number of probe inputs reported.
const PROBES: u32 = 16;
/// Iterations of the 2-instruction calibration loop.
const CALIB_LOOPS: u32 = 100_000;
/// Forward passes per timing run.
const BENCH_REPS: u32 = 20;
/// The microcontroller this build is for (feature `cortex-m7`, with `-C target-cpu=cortex-m7`).
const TARGET: McuTarget = if cfg!(feature = "cortex-m7") {
    McuTarget::CortexM7
} else {
    McuTarget::CortexM4F
};
/// The planner configuration of this build's control loop (`presets::DEVICE_PLAN`, or
/// `presets::DEVICE_PLAN_M7` on the Cortex-M7).
const DEVICE_PLAN: pacoh_core::control::icem::IcemConfig = TARGET.device_plan();
/// The block of inputs the planner evaluates the ensemble in (`Ensemble::predict_block`).
const PLAN_BLOCK: Block = Block::Four;
/// Transitions of the probe window a GrBAL image adapts on (at most its M of them).
const GRBAL_PROBE_WINDOW: usize = pacoh_core::device::grbal::GRBAL_PROBE_WINDOW;

/// The model slot as bytes.
fn model_slot() -> &'static [u8] {
    // SAFETY: MODEL_SLOT..MODEL_SLOT+MODEL_SLOT_LEN is memory that always exists on this board (the top
    // 256 KiB of the 1 MiB code region in memory.x, which the linker leaves to the slot), nothing in this
    // firmware writes it while the slice lives, and u8 has no alignment or validity requirement.
    unsafe { core::slice::from_raw_parts(MODEL_SLOT as *const u8, MODEL_SLOT_LEN) }
}

fn exit(ok: bool) -> ! {
    debug::exit(if ok {
        debug::EXIT_SUCCESS
    } else {
        debug::EXIT_FAILURE
    });
    #[allow(clippy::empty_loop)]
    loop {}
}

/// SysTick ticks taken by `f` (SysTick counts down from its 24-bit reload).
fn ticks(syst: &mut SYST, mut f: impl FnMut()) -> u32 {
    syst.clear_current();
    let start = SYST::get_current();
    f();
    let end = SYST::get_current();
    start.wrapping_sub(end) & 0x00FF_FFFF
}

#[entry]
fn main() -> ! {
    // Everything below this frame is painted, so that the high-water mark can be read later.
    stack::paint();
    #[cfg(feature = "serial-link")]
    {
        let mut out = hio::hstdout();
        if let Ok(o) = out.as_mut() {
            let _ = writeln!(o, "pacoh-firmware: serial link on UART0");
        }
        // The car: observation (x, y, θ, v_x, v_y, ω), action (steering, throttle), 30 Hz.
        link::run(IN - 2, 2, 33_333)
    }
    #[cfg(not(feature = "serial-link"))]
    probe_main()
}

/// Probe mode: validate the model slot, report predictions and instruction counts, exit.
#[allow(dead_code)]
fn probe_main() -> ! {
    let mut out = match hio::hstdout() {
        Ok(o) => o,
        Err(()) => exit(false),
    };
    let Some(mut cp) = cortex_m::Peripherals::take() else {
        exit(false)
    };
    let _ = writeln!(
        out,
        "pacoh-firmware: {} expects {}",
        TARGET.name(),
        CarEnsemble::arch(pacoh_core::Activation::Relu, pacoh_core::Target::Delta)
    );
    // An image meant for another target's planning preset is refused with its code.
    if let Ok(img) = ModelImage::parse_prefix(model_slot())
        && let Some(theirs) = img.target()
        && theirs != TARGET.code()
    {
        let _ = writeln!(
            out,
            "ERR {} the image is meant for target {theirs}, this firmware is {} (code {})",
            pacoh_core::device::firmware::TARGET_CODE,
            TARGET.name(),
            TARGET.code()
        );
        exit(false)
    }
    let syst = &mut cp.SYST;
    syst.set_clock_source(SystClkSource::Core);
    syst.set_reload(0x00FF_FFFF);
    syst.enable_counter();
    // A GrBAL image: one network of this firmware's shape (either activation), adapted before planning.
    if let Ok(img) = ModelImage::parse_prefix(model_slot())
        && img.grbal().is_some()
    {
        let own = CarEnsemble::arch(img.arch().activation, pacoh_core::Target::Delta);
        match ModelImage::parse_for(model_slot(), &own) {
            Ok(img) => exit(grbal_probe(&mut out, syst, &img)),
            Err(e) => {
                let _ = writeln!(out, "ERR {} {}", e.code(), e);
                exit(false)
            }
        }
    }
    let image = match ModelImage::parse_prefix(model_slot())
        .and_then(|img| CarEnsemble::from_image(&img).map(|e| (img, e)))
    {
        Ok(v) => v,
        Err(e) => {
            let _ = writeln!(out, "ERR {} {}", e.code(), e);
            exit(false)
        }
    };
    let (img, ensemble) = image;
    if profile::requested() {
        let _ = writeln!(out, "OK profile");
        exit(profile::run(&mut out, syst, &img));
    }
    let _ = writeln!(
        out,
        "OK image {} bytes crc {:#010x} arch {} weights {}",
        img.total_len(),
        img.crc(),
        img.arch(),
        match img.ensemble_weights() {
            pacoh_core::model::weights::F32Slice::Aligned(_) => "aligned",
            pacoh_core::model::weights::F32Slice::Bytes(_) => "unaligned",
        }
    );

    let mut scratch = EnsembleScratch::new();
    let mut pred = Prediction::default();
    let mut x = [0.0f32; IN];
    for k in 0..PROBES {
        probe_input(k, &mut x);
        ensemble.predict(&x, &mut scratch, &mut pred);
        let mut line = heapless::String::<512>::new();
        if write_report(&mut line, k, &pred).is_err() {
            exit(false);
        }
        let _ = writeln!(out, "{line}");
    }

    // Timing (meaningful under -icount shift=0: 40 instructions per SysTick tick at 25 MHz).
    probe_input(0, &mut x);
    let empty = ticks(syst, || {
        for _ in 0..BENCH_REPS {
            core::hint::black_box(&x);
        }
    });
    // Calibration: a loop of exactly 2 instructions per iteration (subs, bne).
    let calib = calibration(syst);
    let ens = ticks(syst, || {
        for _ in 0..BENCH_REPS {
            ensemble.predict(core::hint::black_box(&x), &mut scratch, &mut pred);
            core::hint::black_box(&pred);
        }
    });
    let mut mlp_scratch = MlpScratch::<WIDTH>::new();
    let mut y = [0.0f32; OUT];
    let one = img
        .ensemble_weights()
        .split_at(img.arch().params_per_particle())
        .map(|(w, _)| w);
    let Some(Ok(one)) = one.map(MlpParams::<IN, WIDTH, DEPTH, OUT>::new) else {
        exit(false)
    };
    let single = ticks(syst, || {
        for _ in 0..BENCH_REPS {
            one.forward(
                img.arch().activation,
                core::hint::black_box(&x),
                &mut mlp_scratch,
                &mut y,
            );
            core::hint::black_box(&y);
        }
    });
    // The ensemble forward on blocks of 2 and 4 inputs (`Ensemble::predict_block`), one `BLOCK` line each
    // (the block of 1 is `ensemble_ticks` above), on the first four probe inputs.
    let probes: [[f32; IN]; 4] = core::array::from_fn(|k| {
        let mut p = [0.0f32; IN];
        probe_input(k as u32, &mut p);
        p
    });
    let xs2 = [probes[0], probes[1]];
    let xs4 = probes;
    let mut preds2 = [Prediction::default(); 2];
    let mut preds4 = [Prediction::default(); 4];
    let mut block2 = pacoh_core::EnsembleBlockScratch::new();
    let mut block4 = pacoh_core::EnsembleBlockScratch::new();
    let t2 = ticks(syst, || {
        for _ in 0..BENCH_REPS {
            ensemble.predict_block(core::hint::black_box(&xs2), &mut block2, &mut preds2);
            core::hint::black_box(&preds2);
        }
    });
    let t4 = ticks(syst, || {
        for _ in 0..BENCH_REPS {
            ensemble.predict_block(core::hint::black_box(&xs4), &mut block4, &mut preds4);
            core::hint::black_box(&preds4);
        }
    });
    // Every member bit for bit its one-input prediction.
    let bits = |p: &Prediction<OUT>| {
        (
            p.mean.map(f32::to_bits),
            p.epistemic_std.map(f32::to_bits),
            p.aleatoric_std.map(|a| a.map(f32::to_bits)),
        )
    };
    let mut one = Prediction::default();
    let mut same = true;
    for (k, x) in probes.iter().enumerate() {
        ensemble.predict(x, &mut scratch, &mut one);
        let mut members = preds4.get(k).into_iter().chain(preds2.get(k));
        same &= members.all(|p| bits(p) == bits(&one));
    }
    if !same {
        let _ = writeln!(
            out,
            "ERR block the block forward differs from the one-input forward"
        );
        exit(false)
    }
    for (size, t) in [(2, t2), (4, t4)] {
        let _ = writeln!(out, "BLOCK size {size} reps {BENCH_REPS} ticks {t}");
    }
    // One iCEM control step on the ensemble, in blocks of PLAN_BLOCK: the compact on-device configuration
    // (`presets::COMPACT_PLAN`), then each smaller configuration of `presets::PLAN_SWEEP`, one `PLAN` line
    // each; then the compact one again in blocks of 1 and 2 (`BPLAN` lines).
    let mut plan_storage = [0.0f32; pacoh_core::device::presets::COMPACT_PLAN_STORAGE];
    let timed = pacoh_core::device::presets::TIMED_PLANS.map(|c| ("PLAN", c, PLAN_BLOCK));
    let compact = pacoh_core::device::presets::COMPACT_PLAN;
    let others = [Block::One, Block::Two].map(|b| ("BPLAN", compact, b));
    for (tag, c, block) in timed.into_iter().chain(others) {
        let mut planned = None;
        let plan = ticks(syst, || {
            planned = pacoh_core::device::presets::car_plan_step(
                c,
                block,
                &ensemble,
                &pacoh_core::device::presets::PLAN_PROBE_STATE,
                &mut plan_storage,
            );
        });
        let Some((action, forwards)) = planned else {
            exit(false)
        };
        let _ = writeln!(
            out,
            "{tag} ticks {plan} forwards {forwards} population {} horizon {} iterations {} elites {} dim {} block {} action {:08x} {:08x}",
            c.population,
            c.horizon,
            c.iterations,
            c.elites,
            pacoh_core::device::presets::CAR_PLAN_DIM,
            block.size(),
            action[0].to_bits(),
            action[1].to_bits()
        );
    }
    if img.actor().is_some() && !actor_probe(&mut out, syst, &img, empty) {
        exit(false)
    }
    report_stack(&mut out);
    let _ = writeln!(
        out,
        "BENCH reps {BENCH_REPS} calib_instructions {} calib_ticks {calib} empty_ticks {empty} ensemble_ticks {ens} mlp_ticks {single} macs_per_particle {} particles {}",
        2 * CALIB_LOOPS,
        img.arch().macs_per_particle(),
        img.arch().particles
    );
    exit(true)
}

/// Prints the stack's high-water mark since boot (`STACK` line: bytes used, bytes the stack has).
fn report_stack(out: &mut impl Write) {
    let (used, size) = stack::used();
    let _ = writeln!(out, "STACK used {used} size {size}");
}

/// SysTick ticks of a loop of exactly `2 · CALIB_LOOPS` instructions (subs, bne).
fn calibration(syst: &mut SYST) -> u32 {
    ticks(syst, || {
        // SAFETY: a register-only countdown loop; touches no memory and no other register.
        unsafe {
            core::arch::asm!("2:", "subs {0}, #1", "bne 2b", inout(reg) CALIB_LOOPS => _, options(nomem, nostack));
        }
    })
}

/// Times a GrBAL image's adaptation and control steps (`GRBAL`, `GPLAN` and `BENCH` lines); `false` if it
/// cannot adapt or plan (a window larger than [`GRBAL_PROBE_WINDOW`]).
fn grbal_probe(out: &mut impl Write, syst: &mut SYST, img: &ModelImage<'static>) -> bool {
    use pacoh_core::device::grbal::{adapt_car, grbal_plan_step, probe_transition, weights_crc};
    use pacoh_core::device::presets::{COMPACT_PLAN_STORAGE, PLAN_PROBE_STATE, TIMED_PLANS};
    let _ = writeln!(
        out,
        "OK grbal image {} bytes crc {:#010x} arch {}",
        img.total_len(),
        img.crc(),
        img.arch()
    );
    let window: [pacoh_core::link::log::Transition; GRBAL_PROBE_WINDOW] =
        core::array::from_fn(|k| probe_transition(k as u32));
    let recent = pacoh_core::link::log::Recent::new(&window, &[]);
    let mut storage =
        [0.0f32; pacoh_core::device::grbal::grbal_storage_len(WIDTH, GRBAL_PROBE_WINDOW)];
    let mut adapted = None;
    let t = ticks(syst, || {
        adapted = adapt_car::<WIDTH>(img, recent, &mut storage).map(|(w, n)| (weights_crc(w), n));
    });
    let Some((crc, points)) = adapted else {
        let _ = writeln!(
            out,
            "ERR grbal-window the probe adapts on at most {GRBAL_PROBE_WINDOW} transitions"
        );
        return false;
    };
    let m = img.grbal().map_or(0, |g| g.window);
    let _ = writeln!(
        out,
        "GRBAL ticks {t} window {m} points {points} crc {crc:08x}"
    );
    let mut plan_storage = [0.0f32; COMPACT_PLAN_STORAGE];
    for c in TIMED_PLANS {
        let mut step = None;
        let t = ticks(syst, || {
            step = grbal_plan_step::<WIDTH>(
                c,
                img,
                recent,
                &PLAN_PROBE_STATE,
                &mut storage,
                &mut plan_storage,
            );
        });
        let Some(s) = step else { return false };
        let _ = writeln!(
            out,
            "GPLAN ticks {t} forwards {} population {} horizon {} iterations {} elites {} dim {} block {} points {} crc {:08x} action {:08x} {:08x}",
            s.forwards,
            c.population,
            c.horizon,
            c.iterations,
            c.elites,
            pacoh_core::device::presets::CAR_PLAN_DIM,
            Block::default().size(),
            s.points,
            s.weights_crc,
            s.action[0].to_bits(),
            s.action[1].to_bits()
        );
    }
    report_stack(out);
    let calib = calibration(syst);
    let _ = writeln!(
        out,
        "BENCH reps 1 calib_instructions {} calib_ticks {calib} empty_ticks 0 ensemble_ticks 0 mlp_ticks 0 macs_per_particle {} particles 1",
        2 * CALIB_LOOPS,
        img.arch().macs_per_particle()
    );
    true
}

/// Reports and times the image's car actor (`ACT` and `ACTOR` lines); `false` if it is not a car actor.
fn actor_probe(
    out: &mut impl Write,
    syst: &mut SYST,
    img: &ModelImage<'static>,
    empty: u32,
) -> bool {
    match img.actor().map(|a| a.arch.width) {
        Some(32) => actor_probe_with::<32>(out, syst, img, empty),
        Some(64) => actor_probe_with::<64>(out, syst, img, empty),
        _ => {
            let _ = writeln!(
                out,
                "ERR invalid-actor the image's actor is not a car actor (2×32 or 2×64)"
            );
            false
        }
    }
}

fn actor_probe_with<const H: usize>(
    out: &mut impl Write,
    syst: &mut SYST,
    img: &ModelImage<'static>,
    empty: u32,
) -> bool {
    type Car<'a, const H: usize> = pacoh_core::model::actor::Actor<'a, { IN - 2 }, H, DEPTH, 2>;
    let Ok(actor) = Car::<H>::from_image(img) else {
        let _ = writeln!(
            out,
            "ERR invalid-actor the image's actor is not a car actor"
        );
        return false;
    };
    let mut scratch = pacoh_core::model::actor::ActorScratch::new();
    let mut x = [0.0f32; IN];
    let mut obs = [0.0f32; IN - 2];
    let mut action = [0.0f32; 2];
    for k in 0..PROBES {
        probe_input(k, &mut x);
        obs.copy_from_slice(&x[..IN - 2]);
        actor.act(&obs, &mut scratch, &mut action);
        let _ = writeln!(
            out,
            "ACT {k} {:08x} {:08x}",
            action[0].to_bits(),
            action[1].to_bits()
        );
    }
    probe_input(0, &mut x);
    obs.copy_from_slice(&x[..IN - 2]);
    let t = ticks(syst, || {
        for _ in 0..BENCH_REPS {
            actor.act(core::hint::black_box(&obs), &mut scratch, &mut action);
            core::hint::black_box(&action);
        }
    });
    let activation = img.actor().map_or("?", |a| a.arch.activation.name());
    let macs = (IN - 2) * H + (DEPTH - 1) * H * H + H * 2;
    let _ = writeln!(
        out,
        "ACTOR ticks {t} empty_ticks {empty} reps {BENCH_REPS} width {H} depth {DEPTH} macs {macs} activation {activation}"
    );
    true
}

#[panic_handler]
fn panic(info: &core::panic::PanicInfo<'_>) -> ! {
    if let Ok(mut out) = hio::hstderr() {
        let _ = writeln!(out, "PANIC {info}");
    }
    exit(false)
}

#[exception]
unsafe fn HardFault(frame: &ExceptionFrame) -> ! {
    if let Ok(mut out) = hio::hstderr() {
        let _ = writeln!(out, "HARDFAULT pc={:#010x}", frame.pc());
    }
    exit(false)
}
