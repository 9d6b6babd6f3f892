//! The Cortex-M4F firmware under QEMU against the x86 build of `pacoh-core`: same image, same probe
//! inputs, the same bits; and corrupted or foreign images refused with the right error.
//!
//! Needs `qemu-system-arm` and the `thumbv7em-none-eabihf` target (the README's test command installs both).

use std::path::PathBuf;
use std::time::Duration;

use firmware_sim::{golden, qemu};
use pacoh_core::device::presets::{McuTarget, Preset};
use pacoh_core::{Activation, ModelImage};

const TIMEOUT: Duration = Duration::from_secs(120);

fn write_tmp(name: &str, bytes: &[u8]) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("pacoh-qemu-tests-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

fn preset(name: &str) -> Preset {
    Preset::by_name(name).unwrap()
}

fn image(preset: Preset, act: Activation, seed: u64, ale: Option<f32>) -> Vec<u8> {
    pacoh_learn::formats::images::random_image(&preset.arch(act), seed, ale).unwrap()
}

fn assert_bit_identical(
    preset_name: &str,
    act: Activation,
    ale: Option<f32>,
    codegen: qemu::Codegen,
) {
    assert_bit_identical_on(McuTarget::CortexM4F, preset_name, act, ale, codegen);
}

fn assert_bit_identical_on(
    target: McuTarget,
    preset_name: &str,
    act: Activation,
    ale: Option<f32>,
    codegen: qemu::Codegen,
) {
    let p = preset(preset_name);
    let bytes = image(p, act, 11, ale);
    let path = write_tmp(
        &format!("{preset_name}-{act:?}-{codegen:?}-{}.img", target.name()),
        &bytes,
    );
    let elf = qemu::build_firmware_for(target, p, codegen).unwrap();
    let run = qemu::run_on(qemu::machine(target), &elf, Some(&path), TIMEOUT).unwrap();
    assert!(
        run.output
            .starts_with(&format!("pacoh-firmware: {} ", target.name())),
        "{}",
        run.output
    );
    assert!(run.success, "firmware failed:\n{}", run.output);
    assert_eq!(run.error, None);
    assert_eq!(run.reports.len(), 16, "{}", run.output);
    assert_eq!(run.reports[0].aleatoric_std.is_some(), ale.is_some());
    let img = ModelImage::parse(&bytes).unwrap();
    golden::compare(&img, &run.reports).unwrap();
    let bench = run.bench.expect("BENCH line");
    assert_eq!(
        bench.calib_ticks * qemu::INSTRUCTIONS_PER_TICK,
        bench.calib_instructions
    );
    assert_eq!(
        bench.macs_per_particle as usize,
        img.arch().macs_per_particle()
    );
    // The device's iCEM control steps plan the same actions as the host, bit for bit, for the compact
    // configuration and every smaller one it times.
    golden::compare_plans(&img, &run.plans, &run.block_plans).unwrap();
    let compact = run.plans[0];
    assert!(
        compact.forwards > 0 && compact.forwards <= (32 + 25 + 20) * 10,
        "{} forwards",
        compact.forwards
    );
    // The forwards dominate a step: a configuration that made more of them took more instructions (rollouts
    // that leave the arena stop early, so the sweep's order by nominal size is not the order by forwards).
    for p in &run.plans {
        for q in &run.plans {
            assert!(
                p.forwards <= q.forwards || p.ticks > q.ticks,
                "{p:?} made more forwards than {q:?} in fewer instructions"
            );
        }
    }
    assert!(run.plans[1..].iter().all(|p| p.ticks < compact.ticks));
    // The planner evaluates the ensemble in blocks of 4 (each weight loaded once for 4 inputs; the firmware
    // checked the block predictions against the one-input ones): fewer instructions per input than one
    // input at a time, and the compact step in blocks of 1 and 2 (same action, checked above) takes more.
    assert_eq!(compact.block, 4);
    let sizes: Vec<u64> = run.blocks.iter().map(|k| k.size).collect();
    assert_eq!(sizes, [2, 4]);
    let per_input = |k: &qemu::BlockBench| k.instructions_per_input(bench.empty_ticks);
    assert!(per_input(&run.blocks[1]) < per_input(&run.blocks[0]));
    assert!(per_input(&run.blocks[0]) < bench.ensemble_instructions());
    let blocks: Vec<u64> = run.block_plans.iter().map(|p| p.block).collect();
    assert_eq!(blocks, [1, 2]);
    assert!(run.block_plans.iter().all(|p| p.ticks > compact.ticks));
    // The stack's high-water mark after the heaviest work: the planner's storage and scratch at least, and
    // within the stated budget.
    let mark = run.stack.expect("STACK line");
    assert!(
        mark.used > 8_000 && mark.used <= qemu::PROBE_STACK_BUDGET,
        "{mark:?}"
    );
}

#[test]
fn car_2x32_relu_matches_x86_bit_for_bit() {
    assert_bit_identical("car-2x32", Activation::Relu, None, qemu::Codegen::M4Default);
}

#[test]
fn car_2x32_tanh_with_aleatoric_matches_x86_bit_for_bit() {
    assert_bit_identical(
        "car-2x32",
        Activation::Tanh,
        Some(0.05),
        qemu::Codegen::M4Default,
    );
}

#[test]
fn car_2x64_vmla_build_matches_x86_bit_for_bit() {
    // VMLA.F32 rounds the product before accumulating (it is not fused), so it must give the same bits,
    // in the layers' products and in tanh's polynomials alike.
    for act in [Activation::Relu, Activation::Tanh] {
        assert_bit_identical("car-2x64", act, None, qemu::Codegen::Vmla);
    }
}

#[test]
fn the_cortex_m7_build_matches_x86_bit_for_bit_and_refuses_bad_images() {
    // The same code built for the Cortex-M7 (its cost model emits VMLA, not fused: the same bits) on
    // QEMU's mps2-an500: predictions, block forwards and planned actions equal the x86 build's.
    let t = McuTarget::CortexM7;
    assert_bit_identical_on(
        t,
        "car-2x32",
        Activation::Tanh,
        Some(0.05),
        qemu::Codegen::M4Default,
    );
    let mut bytes = image(preset("car-2x32"), Activation::Relu, 3, None);
    let at = ModelImage::parse(&bytes).unwrap().payload_offset() + 1000;
    bytes[at] ^= 0x10;
    assert_eq!(refusal_on(t, Some(&bytes), "corrupt.img").0, "crc-mismatch");
    let wide = image(preset("car-2x64"), Activation::Relu, 3, None);
    assert_eq!(refusal_on(t, Some(&wide), "wide.img").0, "arch-mismatch");
    assert_eq!(refusal_on(t, None, "none").0, "bad-magic");
    let m4f = tagged(
        &image(preset("car-2x32"), Activation::Relu, 3, None),
        McuTarget::CortexM4F,
    );
    assert_eq!(refusal_on(t, Some(&m4f), "m4f.img").0, "target-mismatch");
}

/// `bytes` re-encoded naming `target` as the microcontroller it is meant for.
fn tagged(bytes: &[u8], target: McuTarget) -> Vec<u8> {
    let img = ModelImage::parse(bytes).unwrap();
    let w: Vec<f32> = img.ensemble_weights().iter().collect();
    pacoh_learn::formats::export::encode(&pacoh_core::ImageContents {
        arch: img.arch(),
        norm: img.norm(),
        weights: &w,
        aleatoric_std: None,
        actor: None,
        grbal: None,
        quant: None,
        target: Some(target.code()),
    })
    .unwrap()
}

#[test]
fn an_image_for_the_other_targets_preset_is_refused_with_its_code() {
    let base = image(preset("car-2x32"), Activation::Relu, 3, None);
    let (code, msg) = refusal(Some(&tagged(&base, McuTarget::CortexM7)), "m7.img");
    assert_eq!(code, "target-mismatch", "{msg}");
    assert!(msg.contains("cortex-m4f"), "{msg}");
}

#[test]
fn car_actor_matches_x86_bit_for_bit() {
    // the default (2×32) firmware runs 2×32 and 2×64 actors; an actor image still carries its ensemble
    let p = preset("car-2x32");
    let elf = qemu::build_firmware(p, qemu::Codegen::M4Default).unwrap();
    for (width, act) in [(64u16, Activation::Relu), (32, Activation::Tanh)] {
        let actor = pacoh_core::device::presets::CarActor2x32::arch(act).with_width(width);
        let bytes =
            pacoh_learn::formats::images::random_actor_image(&p.arch(Activation::Relu), &actor, 7)
                .unwrap();
        let path = write_tmp(&format!("actor-{width}-{act:?}.img"), &bytes);
        let run = qemu::run(&elf, Some(&path), TIMEOUT).unwrap();
        assert!(run.success, "firmware failed:\n{}", run.output);
        let img = ModelImage::parse(&bytes).unwrap();
        assert_eq!(img.version(), 2);
        golden::compare(&img, &run.reports).unwrap();
        assert_eq!(run.actions.len(), 16, "{}", run.output);
        golden::compare_actions(&img, &run.actions).unwrap();
        // the actions vary with the observation and stay within the bounds
        let actions: Vec<[f32; 2]> = run.actions.iter().map(|a| a.map(f32::from_bits)).collect();
        assert!(actions.windows(2).any(|w| w[0] != w[1]));
        assert!(actions.iter().flatten().all(|a| (-1.0..=1.0).contains(a)));
        let bench = run.actor.expect("ACTOR line");
        assert_eq!(bench.width, u64::from(width));
        assert_eq!(
            bench.macs,
            6 * u64::from(width) + u64::from(width).pow(2) + 2 * u64::from(width)
        );
        eprintln!(
            "actor 2×{width} {act:?}: {:.0} instructions per policy step",
            bench.instructions()
        );
    }
}

fn refusal(bytes: Option<&[u8]>, name: &str) -> (String, String) {
    refusal_on(McuTarget::CortexM4F, bytes, name)
}

fn refusal_on(target: McuTarget, bytes: Option<&[u8]>, name: &str) -> (String, String) {
    let elf =
        qemu::build_firmware_for(target, preset("car-2x32"), qemu::Codegen::M4Default).unwrap();
    let path = bytes.map(|b| write_tmp(&format!("{}-{name}", target.name()), b));
    let run = qemu::run_on(qemu::machine(target), &elf, path.as_deref(), TIMEOUT).unwrap();
    assert!(
        !run.success,
        "firmware accepted a bad image:\n{}",
        run.output
    );
    assert!(run.reports.is_empty());
    run.error
        .unwrap_or_else(|| panic!("no ERR line:\n{}", run.output))
}

#[test]
fn corrupted_image_is_refused_with_crc_mismatch() {
    let mut bytes = image(preset("car-2x32"), Activation::Relu, 3, None);
    let img = ModelImage::parse(&bytes).unwrap();
    let at = img.payload_offset() + 1000;
    bytes[at] ^= 0x10;
    let (code, msg) = refusal(Some(&bytes), "corrupt.img");
    assert_eq!(code, "crc-mismatch", "{msg}");
}

#[test]
fn foreign_architecture_is_refused_with_arch_mismatch() {
    let bytes = image(preset("car-2x64"), Activation::Relu, 3, None);
    let (code, msg) = refusal(Some(&bytes), "wide.img");
    assert_eq!(code, "arch-mismatch", "{msg}");
    assert!(msg.contains("8→2×64→6"), "{msg}");
}

#[test]
fn empty_slot_is_refused_with_bad_magic() {
    let (code, _) = refusal(None, "none");
    assert_eq!(code, "bad-magic");
}

#[test]
fn truncated_image_is_refused() {
    let bytes = image(preset("car-2x32"), Activation::Relu, 3, None);
    // The slot keeps whatever follows (zeros here), so a cut image fails its CRC over those bytes.
    let (code, _) = refusal(Some(&bytes[..bytes.len() / 2]), "half.img");
    assert!(code == "crc-mismatch" || code == "truncated", "{code}");
}

#[test]
fn firmware_fits_the_budget() {
    let elf = qemu::build_firmware(preset("car-2x32"), qemu::Codegen::M4Default).unwrap();
    let s = firmware_sim::elf::sizes(&std::fs::read(elf).unwrap()).unwrap();
    // memory.x gives the code 768 KiB and RAM 192 KiB; the linker enforces those, this checks the reading.
    assert!(s.text > 1000 && s.flash() < 768 * 1024, "{s:?}");
    assert!(s.ram() < 192 * 1024, "{s:?}");
}

#[test]
fn hard_fault_ends_qemu_with_a_failure() {
    // The AN385 board is a Cortex-M3 without an FPU: the first floating-point instruction faults, and the
    // firmware's HardFault handler must end the run with a failure status instead of hanging.
    let elf = qemu::build_firmware(preset("car-2x32"), qemu::Codegen::M4Default).unwrap();
    let bytes = image(preset("car-2x32"), Activation::Relu, 3, None);
    let path = write_tmp("m3.img", &bytes);
    let run = qemu::run_on(&["-machine", "mps2-an385"], &elf, Some(&path), TIMEOUT).unwrap();
    assert!(!run.success);
    assert!(run.output.contains("HARDFAULT"), "{}", run.output);
}

/// A GrBAL image (format version 3) of the car's 2×32 network with random θ, step size 0.003, window M.
fn grbal_image(act: Activation, window: usize) -> Vec<u8> {
    pacoh_learn::formats::images::random_grbal_image(
        &preset("car-2x32").arch(act),
        1,
        0.003,
        window,
    )
    .unwrap()
}

#[test]
fn grbal_adaptation_and_control_steps_are_bit_identical_under_qemu() {
    for act in [Activation::Relu, Activation::Tanh] {
        let bytes = grbal_image(act, 32);
        let path = write_tmp(&format!("grbal-{act:?}.img"), &bytes);
        let elf = qemu::build_firmware(preset("car-2x32"), qemu::Codegen::M4Default).unwrap();
        let run = qemu::run(&elf, Some(&path), TIMEOUT).unwrap();
        assert!(run.success, "firmware failed:\n{}", run.output);
        let img = ModelImage::parse(&bytes).unwrap();
        let adapt = run.grbal.expect("GRBAL line");
        assert_eq!(adapt.points, 32);
        golden::compare_grbal(
            &img,
            pacoh_core::device::grbal::GRBAL_PROBE_WINDOW,
            &adapt,
            &run.grbal_plans,
        )
        .unwrap();
        assert_eq!(
            run.grbal_plans.len(),
            pacoh_core::device::presets::TIMED_PLANS.len()
        );
    }
    // The 2×64 firmware refuses the 2×32 GrBAL image with the architecture's code.
    let path = write_tmp("grbal-2x32-on-2x64.img", &grbal_image(Activation::Relu, 32));
    let elf = qemu::build_firmware(preset("car-2x64"), qemu::Codegen::M4Default).unwrap();
    let run = qemu::run(&elf, Some(&path), TIMEOUT).unwrap();
    assert!(!run.success);
    assert_eq!(run.error.map(|e| e.0).as_deref(), Some("arch-mismatch"));
}

#[test]
fn the_cycle_model_counts_what_qemu_counts() {
    // The profile run's trace, cut at the firmware's marks: each kernel's instruction count from the
    // disassembled blocks must be QEMU's own (its SysTick count, 40 instructions per tick, plus the marks'
    // calls), so that the cycle estimate prices the code that ran.
    let p = preset("car-2x32");
    // A version-4 image: the f32 ensemble and its integer copy (calibrated on synthetic inputs only).
    let bytes = pacoh_learn::formats::integer::integer_image(
        &image(p, Activation::Relu, 11, None),
        &[],
        pacoh_learn::formats::integer::DEFAULT_MARGIN,
    )
    .unwrap();
    let path = write_tmp("profile-2x32.img", &bytes);
    let elf = qemu::build_firmware(p, qemu::Codegen::M4Default).unwrap();
    let prof = qemu::profile_on(&qemu::MPS2_AN386, &elf, &path, Duration::from_secs(300)).unwrap();
    let names: Vec<&str> = prof.kernels.iter().map(|k| k.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "mlp-b1",
            "mlp-b2",
            "mlp-b4",
            "mlp-i16",
            "mlp-i16-portable",
            "ensemble-i16",
            "ensemble-b1",
            "ensemble-b4",
            "control-step",
            "control-step-i16"
        ]
    );
    // The integer copy's first particle through SMLAD: the same bits as the portable kernel on the device
    // and as the x86 build.
    use pacoh_core::model::quant::{Portable, QuantNet};
    let img = ModelImage::parse(&bytes).unwrap();
    let (net, _) = QuantNet::<8, 32, 2, 6>::take(img.quant().unwrap()).unwrap();
    let mut x = [0.0f32; 8];
    pacoh_core::device::probe::probe_input(1, &mut x);
    let mut y = [0.0f32; 6];
    net.forward::<Portable>(&x, &mut y);
    assert!(y.iter().any(|v| *v != 0.0));
    assert_eq!(prof.quant_out, Some(y.map(f32::to_bits).to_vec()));
    assert_eq!(prof.quant_kernels_agree, Some(true));
    // The integer control step: the same action bits as x86's portable planner on the same image.
    let q = pacoh_core::device::presets::QuantCarEnsemble::<32>::from_image(&img).unwrap();
    let mut storage = vec![0.0f32; pacoh_core::device::presets::COMPACT_PLAN_STORAGE];
    let (a, forwards) = pacoh_core::device::presets::car_plan_step_integer::<32, Portable>(
        pacoh_core::device::presets::DEVICE_PLAN,
        &q,
        &pacoh_core::device::presets::PLAN_PROBE_STATE,
        &mut storage,
    )
    .unwrap();
    assert_eq!(
        prof.quant_plan,
        Some((a.map(f32::to_bits), u64::from(forwards)))
    );
    for k in &prof.kernels {
        let counted = k.ticks * qemu::INSTRUCTIONS_PER_TICK;
        let traced = k.segment.instructions;
        assert!(
            counted.abs_diff(traced) <= 128,
            "{}: SysTick {counted}, trace {traced}",
            k.name
        );
        // Every instruction costs at least a cycle, and the loads, the taken branches and the rest more.
        assert!(k.segment.cycles > traced, "{}: {:?}", k.name, k.segment);
        let classes: u64 = k.segment.by_class.iter().map(|(_, n)| n).sum();
        assert_eq!(classes, traced);
    }
    let per_mac = |name: &str| {
        let k = prof.kernels.iter().find(|k| k.name == name).unwrap();
        k.segment.cycles as f64 / k.macs as f64
    };
    // Blocks of 4 inputs take fewer cycles per multiply-add than one input at a time, and SMLAD fewer than
    // the portable integer kernel.
    assert!(per_mac("mlp-b4") < per_mac("mlp-b1"));
    assert!(per_mac("mlp-i16") < per_mac("mlp-i16-portable"));
    assert!(per_mac("ensemble-b4") < per_mac("ensemble-b1"));
    // The hottest block of a dense layer is its inner loop: products in every pass.
    let hot = prof.kernels[2].segment.hottest.as_ref().unwrap();
    assert!(hot.products >= 16 && hot.runs > 10, "{hot:?}");
    let plan = prof.plan.unwrap();
    assert!(plan[3] > 0);
}
