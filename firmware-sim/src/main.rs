//! `firmware-sim`: run the car's firmware under QEMU (see `firmware-sim --help`).

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand, ValueEnum};
use firmware_sim::{golden, qemu};
use pacoh_core::ModelImage;
use pacoh_core::presets::Preset;
use pacoh_core::probe::probe_input;

/// The simulated car: runs the real Cortex-M4F firmware under qemu-system-arm.
#[derive(Debug, Parser)]
#[command(name = "firmware-sim", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum CodegenArg {
    /// LLVM's Cortex-M4 cost model (VMUL + VADD): the shipped build.
    M4,
    /// VMLA multiply-accumulate: fewer instructions, same bits.
    Vmla,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Flash IMAGE into the firmware's model slot, boot it under QEMU (mps2-an386, Cortex-M4F), print its
    /// predictions on the probe inputs and its instruction counts, and check that every predicted number
    /// equals the x86 build's bit for bit. Builds the firmware for the image's architecture first.
    Qemu {
        /// A model image (`pacoh build-image`).
        image: PathBuf,
        /// Firmware code generation.
        #[arg(long, value_enum, default_value = "m4")]
        codegen: CodegenArg,
        /// Wall-clock limit for the QEMU run, in seconds.
        #[arg(long, default_value_t = 60)]
        timeout: u64,
        /// Print the raw firmware output too.
        #[arg(long)]
        raw: bool,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn fmt(v: &[f32]) -> String {
    v.iter()
        .map(|x| format!("{x:>9.5}"))
        .collect::<Vec<_>>()
        .join(" ")
}

fn run(cli: Cli) -> Result<()> {
    let Cmd::Qemu {
        image,
        codegen,
        timeout,
        raw,
    } = cli.command;
    let bytes =
        std::fs::read(&image).with_context(|| format!("cannot read {}", image.display()))?;
    let img = ModelImage::parse(&bytes)
        .with_context(|| format!("{} is not a valid image", image.display()))?;
    let preset = Preset::of(img.arch())
        .with_context(|| format!("{} is not a firmware architecture", img.arch()))?;
    let codegen = match codegen {
        CodegenArg::M4 => qemu::Codegen::M4Default,
        CodegenArg::Vmla => qemu::Codegen::Vmla,
    };
    eprintln!("building the {} firmware ...", preset.name);
    let elf = qemu::build_firmware(preset, codegen)?;
    eprintln!(
        "booting it under qemu-system-arm with {} in the model slot ...",
        image.display()
    );
    let run = qemu::run(&elf, Some(&image), Duration::from_secs(timeout))?;
    if raw {
        print!("{}", run.output);
    }
    if let Some((code, msg)) = &run.error {
        bail!("the firmware refused the image: {code}: {msg}");
    }
    if !run.success {
        bail!("the firmware failed:\n{}", run.output.trim_end());
    }
    println!("firmware accepted {} ({})", image.display(), img.arch());
    println!(
        "probe  input (x, y, θ, v_x, v_y, ω, steer, throttle) → predicted next state (mean ± epistemic std)"
    );
    for r in &run.reports {
        let mut x = [0.0f32; 8];
        probe_input(r.k, &mut x);
        let mean = golden::bits_to_f32(&r.mean);
        let std = golden::bits_to_f32(&r.epistemic_std);
        println!("{:>5}  {}", r.k, fmt(&x));
        println!("       mean {}", fmt(&mean));
        println!("       std  {}", fmt(&std));
    }
    golden::compare(&img, &run.reports)?;
    println!(
        "all {} predictions ({} numbers) are bit-identical to the x86 build of pacoh-core",
        run.reports.len(),
        run.reports.iter().map(|r| r.mean.len() * 2).sum::<usize>()
    );
    let sizes = firmware_sim::elf::sizes(&std::fs::read(&elf)?)?;
    println!(
        "firmware {}: flash {} bytes (text+rodata {}, data {}), static RAM {} bytes (data {}, bss {}); model image {} bytes in the slot",
        preset.name,
        sizes.flash(),
        sizes.text,
        sizes.data,
        sizes.ram(),
        sizes.data,
        sizes.bss,
        bytes.len()
    );
    if let Some(b) = run.bench {
        println!(
            "instructions (qemu -icount shift=0): ensemble forward {:.0} ({:.2} per MAC over {} MACs), one particle {:.0} ({:.2} per MAC)",
            b.ensemble_instructions(),
            b.ensemble_instructions_per_mac(),
            b.macs_per_particle * b.particles,
            b.mlp_instructions(),
            b.mlp_instructions_per_mac()
        );
        if b.calib_ticks * qemu::INSTRUCTIONS_PER_TICK != b.calib_instructions {
            bail!(
                "SysTick calibration off: {} ticks for {} instructions",
                b.calib_ticks,
                b.calib_instructions
            );
        }
    }
    Ok(())
}
