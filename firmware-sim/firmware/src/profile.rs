//! Profile mode (semihosting argument `profile`): each hot kernel runs once between two calls of
//! [`pacoh_profile_mark`], timed with SysTick, so that the host can cut QEMU's execution trace of this run
//! (`-d in_asm,exec,nochain`) into one segment per kernel and estimate its cycles from the executed
//! instructions (`firmware_sim::cycles`). One `PROF` line per kernel: its index, name, SysTick ticks and
//! multiply-adds. For an image with the ensemble's 16-bit integer copy (format version 4,
//! `pacoh_core::model::quant`) the kernels include its first particle through `SMLAD` ([`crate::dsp`]) and
//! through the portable kernel, the integer ensemble and an integer control step: the `QOUT` line reports
//! the first particle's outputs as bit patterns (and whether both kernels gave the same bits), the `QPLAN`
//! line the integer control step's action bits and forwards.

use core::fmt::Write;

use cortex_m::peripheral::SYST;
use pacoh_core::control::planning::Block;
use pacoh_core::device::presets::{CAR_PARTICLES, CAR_STATE_DIM, PLAN_PROBE_STATE};
use pacoh_core::device::presets::{QuantCarEnsemble, car_plan_step_integer};
use pacoh_core::device::probe::probe_input;
use pacoh_core::model::block::MlpBlockScratch;
use pacoh_core::model::mlp::{MlpParams, MlpScratch};
use pacoh_core::model::quant::{Portable, QuantNet};

use crate::dsp::Smlad;
use pacoh_core::{EnsembleBlockScratch, EnsembleScratch, ModelImage, Prediction};

use crate::{CarEnsemble, DEPTH, IN, OUT, WIDTH, ticks};

/// The probe input the kernels run on (`probe_input(PROFILE_PROBE, …)`).
pub const PROFILE_PROBE: u32 = 1;

/// Whether the semihosting command line holds the word `profile`.
pub fn requested() -> bool {
    let mut buf = [0u8; 128];
    // The semihosting SYS_GET_CMDLINE block: the buffer and its length, which the host overwrites.
    let mut block = [buf.as_mut_ptr() as usize, buf.len()];
    // SAFETY: SYS_GET_CMDLINE writes at most `block[1]` bytes into `buf` and the length into `block[1]`;
    // both live until the call returns.
    let status = unsafe {
        cortex_m_semihosting::syscall1(
            cortex_m_semihosting::nr::GET_CMDLINE,
            block.as_mut_ptr() as usize,
        )
    };
    let len = block[1].min(buf.len());
    status == 0
        && buf
            .get(..len)
            .is_some_and(|b| b.split(|&c| c == b' ').any(|w| w == b"profile"))
}

/// Called before (`2k`) and after (`2k + 1`) kernel `k`: the host finds its address in the ELF and cuts the
/// trace there.
#[unsafe(no_mangle)]
#[inline(never)]
pub extern "C" fn pacoh_profile_mark(k: u32) {
    core::hint::black_box(k);
}

/// Runs and reports every profiled kernel on `image`'s ensemble; `false` if the image does not fit.
pub fn run(out: &mut impl Write, syst: &mut SYST, img: &ModelImage<'static>) -> bool {
    let Ok(ensemble) = CarEnsemble::from_image(img) else {
        return false;
    };
    let Some(Ok(one)) = img
        .ensemble_weights()
        .split_at(img.arch().params_per_particle())
        .map(|(w, _)| MlpParams::<IN, WIDTH, DEPTH, OUT>::new(w))
    else {
        return false;
    };
    let act = img.arch().activation;
    let mut x = [0.0f32; IN];
    probe_input(PROFILE_PROBE, &mut x);
    let macs = img.arch().macs_per_particle() as u32;
    let particles = img.arch().particles as u32;
    let mut k = 0u32;
    let mut report = |name: &str, macs: u32, f: &mut dyn FnMut()| {
        let t = ticks(syst, || {
            pacoh_profile_mark(2 * k);
            f();
            pacoh_profile_mark(2 * k + 1);
        });
        let _ = writeln!(out, "PROF {k} {name} ticks {t} macs {macs}");
        k += 1;
    };
    let (mut y, mut s) = ([0.0f32; OUT], MlpScratch::<WIDTH>::new());
    report("mlp-b1", macs, &mut || {
        one.forward(act, core::hint::black_box(&x), &mut s, &mut y);
        core::hint::black_box(&y);
    });
    let (mut y2, mut s2) = ([[0.0f32; OUT]; 2], MlpBlockScratch::<WIDTH, 2>::new());
    report("mlp-b2", 2 * macs, &mut || {
        one.forward_block(act, core::hint::black_box(&[x; 2]), &mut s2, &mut y2);
        core::hint::black_box(&y2);
    });
    let (mut y4, mut s4) = ([[0.0f32; OUT]; 4], MlpBlockScratch::<WIDTH, 4>::new());
    report("mlp-b4", 4 * macs, &mut || {
        one.forward_block(act, core::hint::black_box(&[x; 4]), &mut s4, &mut y4);
        core::hint::black_box(&y4);
    });
    // The image's 16-bit integer copy (format version 4), if it carries one: its first particle through
    // SMLAD and through the portable kernel, the ensemble and a control step through SMLAD.
    let integer = QuantCarEnsemble::<WIDTH>::from_image(img).ok();
    let first = img
        .quant()
        .and_then(|q| QuantNet::<IN, WIDTH, DEPTH, OUT>::take(q).ok())
        .map(|(net, _)| net);
    let (mut yq, mut yp) = ([0.0f32; OUT], [0.0f32; OUT]);
    if let Some(q) = first {
        report("mlp-i16", macs, &mut || {
            q.forward::<Smlad>(core::hint::black_box(&x), &mut yq);
            core::hint::black_box(&yq);
        });
        report("mlp-i16-portable", macs, &mut || {
            q.forward::<Portable>(core::hint::black_box(&x), &mut yp);
            core::hint::black_box(&yp);
        });
    }
    if let Some(e) = &integer {
        let (mut p, mut each) = (Prediction::default(), [[0.0f32; OUT]; CAR_PARTICLES]);
        report("ensemble-i16", particles * macs, &mut || {
            e.predict::<Smlad>(core::hint::black_box(&x), &mut each, &mut p);
            core::hint::black_box(&p);
        });
    }
    let (mut p, mut es) = (Prediction::default(), EnsembleScratch::new());
    report("ensemble-b1", particles * macs, &mut || {
        ensemble.predict(core::hint::black_box(&x), &mut es, &mut p);
        core::hint::black_box(&p);
    });
    let (mut p4, mut es4) = ([Prediction::default(); 4], EnsembleBlockScratch::new());
    report("ensemble-b4", 4 * particles * macs, &mut || {
        ensemble.predict_block(core::hint::black_box(&[x; 4]), &mut es4, &mut p4);
        core::hint::black_box(&p4);
    });
    let mut storage = [0.0f32; pacoh_core::device::presets::COMPACT_PLAN_STORAGE];
    let state: [f32; CAR_STATE_DIM] = PLAN_PROBE_STATE;
    let mut forwards = 0;
    report("control-step", 0, &mut || {
        forwards = pacoh_core::device::presets::car_plan_step(
            crate::DEVICE_PLAN,
            Block::default(),
            &ensemble,
            &state,
            &mut storage,
        )
        .map_or(0, |(_, f)| f);
    });
    let mut planned = None;
    if let Some(e) = &integer {
        report("control-step-i16", 0, &mut || {
            planned =
                car_plan_step_integer::<WIDTH, Smlad>(crate::DEVICE_PLAN, e, &state, &mut storage);
        });
    }
    let c = crate::DEVICE_PLAN;
    let _ = writeln!(
        out,
        "PROFPLAN population {} horizon {} iterations {} forwards {forwards}",
        c.population, c.horizon, c.iterations
    );
    if first.is_some() {
        // The portable kernel's outputs must be SMLAD's, bit for bit.
        let _ = write!(out, "QOUT");
        for v in yq {
            let _ = write!(out, " {:08x}", v.to_bits());
        }
        let _ = writeln!(
            out,
            " {}",
            if yq.map(f32::to_bits) == yp.map(f32::to_bits) {
                "same"
            } else {
                "differ"
            }
        );
    }
    if let Some((a, f)) = planned {
        let _ = writeln!(
            out,
            "QPLAN {:08x} {:08x} forwards {f}",
            a[0].to_bits(),
            a[1].to_bits()
        );
    }
    true
}
