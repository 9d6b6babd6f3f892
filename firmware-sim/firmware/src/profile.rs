//! Profile mode (semihosting argument `profile`): each hot kernel runs once between two calls of
//! [`pacoh_profile_mark`], timed with SysTick, so that the host can cut QEMU's execution trace of this run
//! (`-d in_asm,exec,nochain`) into one segment per kernel and estimate its cycles from the executed
//! instructions (`firmware_sim::cycles`). One `PROF` line per kernel: its index, name, SysTick ticks and
//! multiply-adds. For a ReLU image the kernels include the 16-bit fixed-point copy of the first particle
//! (`pacoh_core::model::quant`), whose outputs the `QOUT` line reports as bit patterns.

use core::fmt::Write;

use cortex_m::peripheral::SYST;
use pacoh_core::control::planning::Block;
use pacoh_core::device::presets::{CAR_STATE_DIM, PLAN_PROBE_STATE};
use pacoh_core::device::probe::probe_input;
use pacoh_core::model::block::MlpBlockScratch;
use pacoh_core::model::mlp::{MlpParams, MlpScratch};
use pacoh_core::model::quant::{Portable, QuantNet, interval_ranges, quantise};
use pacoh_core::{EnsembleBlockScratch, EnsembleScratch, ModelImage, Prediction};

use crate::{CarEnsemble, DEPTH, IN, OUT, WIDTH, ticks};

/// The declared input range of the quantised network, in standard deviations of the normalised inputs.
pub const QUANT_RANGE: f32 = 8.0;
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
    // The 16-bit fixed-point copy of the first particle (ReLU images), inputs within ±QUANT_RANGE and
    // the hidden ranges their interval bounds: through SMLAD, and through the portable kernel.
    let mut bytes = [0u8; QuantNet::<IN, WIDTH, DEPTH, OUT>::LEN];
    let mut ranges = [0.0f32; DEPTH + 1];
    let quantised = interval_ranges(&one, QUANT_RANGE, &mut ranges)
        .and_then(|()| quantise(&one, act, &ranges, &mut bytes))
        .and_then(|()| QuantNet::<IN, WIDTH, DEPTH, OUT>::new(&bytes));
    let mut yq = [0.0f32; OUT];
    let mut yp = [0.0f32; OUT];
    if let Ok(q) = quantised {
        report("mlp-i16", macs, &mut || {
            q.forward::<crate::dsp::Smlad>(core::hint::black_box(&x), &mut yq);
            core::hint::black_box(&yq);
        });
        report("mlp-i16-portable", macs, &mut || {
            q.forward::<Portable>(core::hint::black_box(&x), &mut yp);
            core::hint::black_box(&yp);
        });
    }
    let quantised = quantised.is_ok() && yq.map(f32::to_bits) == yp.map(f32::to_bits);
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
    let c = crate::DEVICE_PLAN;
    let _ = writeln!(
        out,
        "PROFPLAN population {} horizon {} iterations {} forwards {forwards}",
        c.population, c.horizon, c.iterations
    );
    if quantised {
        let _ = write!(out, "QOUT");
        for v in yq {
            let _ = write!(out, " {:08x}", v.to_bits());
        }
        let _ = writeln!(out);
    }
    true
}
