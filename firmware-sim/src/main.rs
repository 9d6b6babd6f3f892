//! `firmware-sim`: the simulated car — plants, the virtual MCU on a socket, data collection, rollouts, and
//! the Cortex-M firmware under QEMU (see `firmware-sim --help`).

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand, ValueEnum};
use firmware_sim::collect::{CollectPlan, random_task_names};
use firmware_sim::rollout::RolloutArgs;
use firmware_sim::serve::ServeOptions;
use firmware_sim::vmcu::{VirtualMcu, erased_flash};
use firmware_sim::{golden, plant, qemu};
use pacoh_core::ModelImage;
use pacoh_core::device::presets::Preset;
use pacoh_core::device::probe::probe_input;
use pacoh_core::link::protocol::PolicyKind;

/// The simulated car: plant models (RC car, pendulum, cart-pole) driven by the car's own firmware logic
/// (the virtual MCU), served on a socket or run in process; and the real Cortex-M4F firmware under
/// qemu-system-arm.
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

#[derive(Clone, Copy, Debug, ValueEnum)]
enum TargetArg {
    /// A Cortex-M4F at 168 MHz (QEMU's mps2-an386): the car's.
    CortexM4f,
    /// A Cortex-M7 at 480 MHz (QEMU's mps2-an500).
    CortexM7,
}

impl TargetArg {
    fn mcu(self) -> pacoh_core::device::presets::McuTarget {
        match self {
            TargetArg::CortexM4f => pacoh_core::device::presets::McuTarget::CortexM4F,
            TargetArg::CortexM7 => pacoh_core::device::presets::McuTarget::CortexM7,
        }
    }
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum ActivationArg {
    /// max(x, 0).
    Relu,
    /// tanh(x).
    Tanh,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum PolicyArg {
    /// Colored-noise exploration (power-law exponent `--noise-beta`, std `--noise-scale`, clipped).
    Random,
    /// All actions zero.
    Zero,
    /// A fixed sinusoidal excitation, the same every episode.
    Scripted,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Run a simulated car (the virtual MCU: pacoh-core's controller step, log ring and A/B flash slots) on
    /// a Unix socket at PORT, for `pacoh status`, `pacoh flash` and `pacoh pull-logs`. Ctrl-C stops it.
    Serve(ServeArgs),
    /// Collect transition logs as the car would upload them: episodes on the virtual MCU with the chosen
    /// policy, the log pulled over the serial protocol after each. Writes DIR/<task>.pcohlog per task
    /// (readable by `pacoh meta-train --data DIR`), DIR/episodes.csv and DIR/collect.toml.
    Collect(CollectArgs),
    /// Step a plant from a given initial state with a given action sequence; writes the state trajectory
    /// as CSV (no sensor noise unless --noise-seed).
    Rollout(RolloutArgs),
    /// The oracle: iCEM planning on the true plant (the ceiling for the learning agents); prints each
    /// episode's return, steps and wall time.
    Plan(PlanArgs),
    /// List the plants and their named tasks.
    Plants,
    /// Print the tasks of an Ant-Direction task set, comma-separated, for `pacoh experiment
    /// --train-task-names` or `--test-task-names`: SPEC is `<count>[@<seed>][:<from>-<to>]`, `count` goal
    /// angles drawn once from `seed` (default 0), uniformly on [from, to) degrees (default the circle).
    #[cfg(feature = "mujoco")]
    TaskSet {
        /// The set, e.g. `15` (15 fixed directions), `40@1:0-90` (the study's quarter-range training split).
        spec: String,
    },
    /// Flash IMAGE into the firmware's model slot, boot it under QEMU (mps2-an386, Cortex-M4F), print its
    /// predictions on the probe inputs and its instruction counts, and check that every predicted number
    /// equals the x86 build's bit for bit. Builds the firmware for the image's architecture first.
    Qemu(QemuArgs),
}

/// The options of `firmware-sim serve`.
#[derive(Debug, clap::Args)]
struct ServeArgs {
    /// Plant.
    #[arg(long, default_value = "car")]
    plant: String,
    /// Task or setting (e.g. `slick-grippy-200g-fast`, `random-7`, `default`).
    #[arg(long, default_value = "default")]
    setting: String,
    /// Socket path to listen on (a stale socket there is replaced).
    #[arg(long)]
    port: PathBuf,
    /// Run episodes at the plant's control rate instead of as fast as possible.
    #[arg(long)]
    realtime: bool,
    /// Exit after this many client connections have closed.
    #[arg(long)]
    max_clients: Option<usize>,
    /// The car's firmware build: the architecture it accepts (car-2x32 or car-2x64; the serial-link
    /// firmware is car-2x32). Other plants accept any valid image of their dimensions.
    #[arg(long, default_value = "car-2x32")]
    arch: String,
    /// The activation of that build.
    #[arg(long, value_enum, default_value = "relu")]
    activation: ActivationArg,
}

/// The options of `firmware-sim collect`.
#[derive(Debug, clap::Args)]
struct CollectArgs {
    /// Plant.
    #[arg(long, default_value = "car")]
    plant: String,
    /// Tasks/settings, comma-separated (e.g. `grippy-grippy-0g-slow,slick-slick-200g-fast`).
    #[arg(long, value_delimiter = ',', conflicts_with = "random_tasks")]
    setting: Vec<String>,
    /// Instead of named settings: N tasks drawn from the plant's task distribution.
    #[arg(long)]
    random_tasks: Option<usize>,
    /// Episodes per task.
    #[arg(long, default_value_t = 5)]
    episodes: u32,
    /// Instead of --episodes: episodes until N transitions per task are logged, exactly N kept (7200 =
    /// 4 minutes of driving at 30 Hz).
    #[arg(long)]
    transitions: Option<u32>,
    /// Policy.
    #[arg(long, value_enum, default_value = "random")]
    policy: PolicyArg,
    /// Power-law exponent of the random policy's noise (0 white, 2 ≈ Brownian).
    #[arg(long, default_value_t = 2.0)]
    noise_beta: f32,
    /// Standard deviation of the random policy's noise before clipping to [−1, 1].
    #[arg(long, default_value_t = 0.5)]
    noise_scale: f32,
    /// Step limit per episode (default: the plant's).
    #[arg(long)]
    max_steps: Option<u32>,
    /// Master seed (tasks, resets, noise).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
    /// Replace the logs of an earlier collection in the folder.
    #[arg(long)]
    force: bool,
}

/// The options of `firmware-sim plan`.
#[derive(Debug, clap::Args)]
struct PlanArgs {
    /// Plant.
    #[arg(long, default_value = "car")]
    plant: String,
    /// Task or setting.
    #[arg(long, default_value = "default")]
    task: String,
    /// Episodes.
    #[arg(long, default_value_t = 1)]
    episodes: usize,
    /// Planning horizon.
    #[arg(long, default_value_t = 16)]
    horizon: usize,
    /// Sequences at the first iteration.
    #[arg(long, default_value_t = 100)]
    population: usize,
    /// Elites.
    #[arg(long, default_value_t = 10)]
    elites: usize,
    /// Iterations per step.
    #[arg(long, default_value_t = 3)]
    iterations: usize,
    /// Power-law exponent of the sampling noise.
    #[arg(long, default_value_t = 2.0)]
    noise_beta: f32,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

/// The options of `firmware-sim qemu`.
#[derive(Debug, clap::Args)]
struct QemuArgs {
    /// A model image (`pacoh build-image`).
    image: PathBuf,
    /// Firmware code generation.
    #[arg(long, value_enum, default_value = "m4")]
    codegen: CodegenArg,
    /// The microcontroller to build for and boot.
    #[arg(long, value_enum, default_value = "cortex-m4f")]
    target: TargetArg,
    /// Wall-clock limit for the QEMU run, in seconds.
    #[arg(long, default_value_t = 60)]
    timeout: u64,
    /// Print the raw firmware output too.
    #[arg(long)]
    raw: bool,
    /// Skip the profile run (the Cortex-M4 cycle estimates of the hot kernels from QEMU's execution
    /// trace).
    #[arg(long)]
    no_cycles: bool,
}

fn main() -> ExitCode {
    pacoh_core::files::exit_quietly_on_broken_pipe();
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        // Help and version, and the help of a bare `firmware-sim`, as clap writes them.
        Err(e) if !e.use_stderr() || std::env::args_os().len() <= 1 => e.exit(),
        Err(e) => {
            eprintln!("{}", pacoh_core::files::usage_line(&e.to_string()));
            return ExitCode::from(2);
        }
    };
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => ExitCode::from(pacoh_core::files::report_failure(&*e, &format!("{e:#}"))),
    }
}

fn fmt(v: &[f32]) -> String {
    v.iter()
        .map(|x| format!("{x:>9.5}"))
        .collect::<Vec<_>>()
        .join(" ")
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Cmd::Qemu(a) => run_qemu(&a),
        Cmd::Serve(a) => serve(a),
        Cmd::Collect(a) => collect(a),
        Cmd::Rollout(args) => firmware_sim::rollout::run(&args),
        Cmd::Plan(a) => plan(a),
        Cmd::Plants => plants(),
        #[cfg(feature = "mujoco")]
        Cmd::TaskSet { spec } => {
            let set = plant::mujoco::ant::TaskSet::parse(&spec)?;
            println!("{}", set.names().join(","));
            Ok(())
        }
    }
}

/// `firmware-sim serve`.
fn serve(a: ServeArgs) -> Result<()> {
    let ServeArgs {
        plant,
        setting,
        port,
        realtime,
        max_clients,
        arch,
        activation,
    } = a;
    let preset = Preset::by_name(&arch).with_context(|| {
        format!("unknown --arch {arch:?}; the firmware builds are car-2x32, car-2x64")
    })?;
    let activation = match activation {
        ActivationArg::Relu => pacoh_core::Activation::Relu,
        ActivationArg::Tanh => pacoh_core::Activation::Tanh,
    };
    let p = plant::by_name(&plant, Some(&setting))?;
    firmware_sim::vmcu::check_fits(p.as_ref())?;
    let listener = firmware_sim::serve::bind(&port)?;
    eprintln!(
        "simulated {} ({}) listening on {}; Ctrl-C stops",
        p.name(),
        p.task(),
        port.display()
    );
    let car = p.obs_dim() == pacoh_core::device::presets::CAR_STATE_DIM
        && p.action_dim() == pacoh_core::device::presets::CAR_ACTION_DIM;
    let expected = car.then(|| preset.arch(activation));
    let mut mcu = VirtualMcu::with_arch(p, erased_flash(), expected);
    let stop = std::sync::atomic::AtomicBool::new(false);
    let opts = ServeOptions {
        realtime,
        max_clients,
    };
    let r = firmware_sim::serve::serve(&listener, &mut mcu, opts, &stop);
    let _ = std::fs::remove_file(&port);
    r
}

/// `firmware-sim collect`.
fn collect(a: CollectArgs) -> Result<()> {
    let CollectArgs {
        plant,
        setting,
        random_tasks,
        episodes,
        transitions,
        policy,
        noise_beta,
        noise_scale,
        max_steps,
        seed,
        out,
        force,
    } = a;
    let tasks = match random_tasks {
        Some(n) => {
            firmware_sim::collect::check_tasks(n)?;
            random_task_names(n, seed)
        }
        None if setting.is_empty() => {
            bail!("name the tasks: --setting NAME[,NAME...] or --random-tasks N")
        }
        None => setting,
    };
    if !(noise_beta.is_finite() && noise_scale.is_finite() && noise_scale >= 0.0) {
        bail!("--noise-beta must be finite and --noise-scale finite and ≥ 0");
    }
    let policy = match policy {
        PolicyArg::Random => PolicyKind::Random {
            beta: noise_beta,
            scale: noise_scale,
        },
        PolicyArg::Zero => PolicyKind::Zero,
        PolicyArg::Scripted => PolicyKind::Scripted,
    };
    // Check every name and every output before any work.
    for t in &tasks {
        plant::by_name(&plant, Some(t))?;
    }
    let mut files: Vec<String> = tasks.iter().map(|t| format!("{t}.pcohlog")).collect();
    files.extend(["episodes.csv".to_string(), "collect.toml".to_string()]);
    let names: Vec<&str> = files.iter().map(String::as_str).collect();
    pacoh_core::files::OutputRule::new::<&std::path::Path>([], force).files_in(&out, &names)?;
    let plan = CollectPlan {
        plant,
        tasks,
        episodes,
        policy,
        seed,
        max_steps,
        transitions,
    };
    plan.check()?;
    let files = firmware_sim::collect::collect(&plan, &out)?;
    println!("wrote {} log files to {}", files.len(), out.display());
    Ok(())
}

/// `firmware-sim plan`.
fn plan(a: PlanArgs) -> Result<()> {
    let PlanArgs {
        plant,
        task,
        episodes,
        horizon,
        population,
        elites,
        iterations,
        noise_beta,
        seed,
    } = a;
    let mut p = plant::by_name(&plant, Some(&task))?;
    let cfg = pacoh_core::control::icem::IcemConfig {
        horizon,
        population,
        elites,
        iterations,
        noise_beta,
        ..Default::default()
    };
    println!("episode,return,steps,seconds");
    for (e, r) in firmware_sim::oracle::oracle_episodes(p.as_mut(), cfg, episodes, seed)?
        .iter()
        .enumerate()
    {
        println!("{e},{:.3},{},{:.3}", r.episode_return, r.steps, r.seconds);
    }
    Ok(())
}

/// `firmware-sim plants`.
fn plants() -> Result<()> {
    for name in plant::PLANTS {
        let p = plant::by_name(name, None)?;
        println!(
            "{name}: state ({}), observation ({}), action ({}), dt {} s, {} steps",
            p.state_names().join(", "),
            p.obs_names().join(", "),
            p.action_names().join(", "),
            p.dt(),
            p.max_steps()
        );
    }
    println!(
        "car settings: {}",
        plant::car::hardware_task_names().join(", ")
    );
    println!(
        "cartpole grid: train {}; test {}",
        plant::cartpole::mlgp_train_tasks().join(", "),
        plant::cartpole::mlgp_test_tasks().join(", ")
    );
    println!("every plant: default, random-<seed>");
    if cfg!(feature = "mujoco") {
        println!("cheetah-dir: forward (the default), backward");
        println!(
            "ant-dir: angle<degrees> (default angle0); task sets: `firmware-sim task-set <count>[@<seed>][:<from>-<to>]`"
        );
    } else {
        println!(
            "MuJoCo plants ({}): not in this build (`bash scripts/setup.sh`, then build with `--features mujoco`)",
            plant::MUJOCO_PLANTS.join(", ")
        );
    }
    Ok(())
}

fn run_qemu(a: &QemuArgs) -> Result<()> {
    let QemuArgs {
        image,
        codegen,
        target,
        timeout,
        raw,
        no_cycles,
    } = a;
    let target = target.mcu();
    let (timeout, raw) = (*timeout, *raw);
    let bytes = std::fs::read(image).with_context(|| format!("cannot read {}", image.display()))?;
    let img = ModelImage::parse(&bytes)
        .with_context(|| format!("{} is not a valid image", image.display()))?;
    // A GrBAL image is one network of a firmware ensemble's shape.
    let net = pacoh_core::Arch {
        particles: pacoh_core::device::presets::CAR_PARTICLES as u16,
        ..*img.arch()
    };
    let preset = Preset::of(if img.grbal().is_some() {
        &net
    } else {
        img.arch()
    })
    .with_context(|| format!("{} is not a firmware architecture", img.arch()))?;
    let codegen = match *codegen {
        CodegenArg::M4 => qemu::Codegen::M4Default,
        CodegenArg::Vmla => qemu::Codegen::Vmla,
    };
    eprintln!("building the {} firmware ...", preset.name);
    let elf = qemu::build_firmware_for(target, preset, codegen)?;
    eprintln!(
        "booting it under qemu-system-arm with {} in the model slot ...",
        image.display()
    );
    let run = qemu::run_on(
        qemu::machine(target),
        &elf,
        Some(image),
        Duration::from_secs(timeout),
    )?;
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
    if let Some(spec) = img.grbal() {
        return print_grbal(target, &img, spec, &run);
    }
    print_predictions(&img, &run)?;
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
    if img.actor().is_some() {
        print_actor(&img, &run)?;
    }
    print_stack(&run)?;
    if let Some(b) = run.bench {
        println!(
            "instructions (qemu -icount shift=0): ensemble forward {:.0} ({:.2} per MAC over {} MACs), one particle {:.0} ({:.2} per MAC)",
            b.ensemble_instructions(),
            b.ensemble_instructions_per_mac(),
            b.macs_per_particle * b.particles,
            b.mlp_instructions(),
            b.mlp_instructions_per_mac()
        );
        let macs = (b.macs_per_particle * b.particles) as f64;
        for k in &run.blocks {
            let per = k.instructions_per_input(b.empty_ticks);
            println!(
                "  ensemble forward in blocks of {}: {per:.0} instructions per input ({:.2} per MAC), {:.2}× the one-input forward",
                k.size,
                per / macs,
                b.ensemble_instructions() / per
            );
        }
        if !run.plans.is_empty() {
            print_plans(target, &img, &run, &b)?;
        }
        if !*no_cycles {
            eprintln!("profiling the kernels under QEMU's execution trace ...");
            let p = qemu::profile_on(
                qemu::machine(target),
                &elf,
                image,
                Duration::from_secs(timeout.max(120)),
            )?;
            print_profile(target, &p, &run.plans);
        }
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

/// A GrBAL image's adaptation and control steps on the device, checked against the x86 build bit for bit,
/// with their instruction counts against the 30 Hz budget.
fn print_grbal(
    target: pacoh_core::device::presets::McuTarget,
    img: &ModelImage<'_>,
    spec: pacoh_core::image::format::GrbalSpec,
    run: &qemu::FirmwareRun,
) -> Result<()> {
    use pacoh_core::device::grbal::GRBAL_PROBE_WINDOW;
    let device_plan = target.device_plan();
    let adapt = run
        .grbal
        .context("the firmware printed no GRBAL line for the GrBAL image")?;
    golden::compare_grbal(img, GRBAL_PROBE_WINDOW, &adapt, &run.grbal_plans)?;
    print_stack(run)?;
    let budget = target.control_budget_cycles();
    println!(
        "GrBAL: α {}, M {}; the adapted weights (CRC {:08x}) and all {} planned actions are bit-identical to the x86 build of pacoh-core",
        spec.inner_lr,
        spec.window,
        adapt.crc,
        run.grbal_plans.len()
    );
    println!(
        "instructions (qemu -icount shift=0): one adaptation step on {} transitions {} ({:.1} % of the {budget} of a 30 Hz period on the {})",
        adapt.points,
        adapt.instructions(),
        100.0 * adapt.instructions() as f64 / budget as f64,
        target.name()
    );
    println!("control step (adapt + greedy iCEM on the adapted network):");
    println!("population horizon iterations elites  forwards  instructions  of budget");
    for (p, g) in &run.grbal_plans {
        println!(
            "{:>10} {:>7} {:>10} {:>6} {:>9} {:>13} {:>8.1} %{}",
            p.population,
            p.horizon,
            p.iterations,
            p.elites,
            p.forwards,
            g.instructions(),
            100.0 * g.instructions() as f64 / budget as f64,
            if (p.population, p.horizon, p.iterations, p.elites)
                == (
                    device_plan.population as u64,
                    device_plan.horizon as u64,
                    device_plan.iterations as u64,
                    device_plan.elites as u64
                )
            {
                "  (the control loop's)"
            } else {
                ""
            }
        );
    }
    match run
        .grbal_plans
        .iter()
        .filter(|(_, g)| g.instructions() <= budget)
        .max_by_key(|(p, _)| p.forwards)
    {
        Some((p, g)) => println!(
            "largest timed configuration within the 30 Hz budget: population {}, horizon {}, {} iteration(s): {} instructions",
            p.population,
            p.horizon,
            p.iterations,
            g.instructions()
        ),
        None => println!("no timed configuration fits the 30 Hz budget"),
    }
    Ok(())
}

/// The profile run: instructions (SysTick and trace) and estimated Cortex-M4 cycles per kernel, the hottest
/// loop of each, and the planner steps' cycles at the profiled control step's cycles per instruction.
fn print_profile(
    target: pacoh_core::device::presets::McuTarget,
    p: &qemu::Profile,
    plans: &[qemu::PlanBench],
) {
    use pacoh_core::device::presets::McuTarget;
    let m7 = target == McuTarget::CortexM7;
    let cycles_of = |s: &firmware_sim::cycles::Segment| if m7 { s.m7_cycles } else { s.cycles };
    println!(
        "{} cycle estimates (firmware_sim::cycles over QEMU's trace of one run of each kernel: {}):",
        target.name(),
        if m7 {
            "a dual-issue model; Arm publishes no Cortex-M7 instruction timings"
        } else {
            "the Cortex-M4 TRM's timings"
        }
    );
    println!(
        "  {:<13} {:>8} {:>13} {:>12} {:>10} {:>9} {:>10} {:>6}   hottest block: instr / M4 cycles / products per pass",
        "kernel",
        "MACs",
        "instr (tick)",
        "instr (trace)",
        "cycles",
        "instr/MAC",
        "cycles/MAC",
        "CPI"
    );
    for k in &p.kernels {
        let s = &k.segment;
        let per = |v: u64| {
            if k.macs > 0 {
                format!("{:.2}", v as f64 / k.macs as f64)
            } else {
                "-".into()
            }
        };
        let hot = s.hottest.as_ref().map_or(String::new(), |h| {
            format!(
                "{} / {:.1} / {} ({} passes)",
                h.insns.len(),
                h.cycles_per_run,
                h.products,
                h.runs
            )
        });
        println!(
            "  {:<13} {:>8} {:>13} {:>12} {:>10} {:>9} {:>10} {:>6.2}   {hot}",
            k.name,
            k.macs,
            k.ticks * qemu::INSTRUCTIONS_PER_TICK,
            s.instructions,
            cycles_of(s),
            per(s.instructions),
            per(cycles_of(s)),
            cycles_of(s) as f64 / s.instructions.max(1) as f64
        );
    }
    let Some(step) = p.kernels.iter().find(|k| k.name == "control-step") else {
        return;
    };
    let cpi = cycles_of(&step.segment) as f64 / step.segment.instructions.max(1) as f64;
    let budget = target.control_budget_cycles() as f64;
    let mhz = target.clock_hz() as f64 / 1e6;
    println!(
        "  planner steps at the control step's {cpi:.2} cycles per instruction, against 30 Hz at {mhz:.0} MHz ({budget:.0} cycles):"
    );
    for q in plans {
        let cycles = q.instructions() as f64 * cpi;
        println!(
            "    {:>3} × {:>2} × {} : {:>11.0} cycles, {:>6.1} ms {}",
            q.population,
            q.horizon,
            q.iterations,
            cycles,
            cycles / (mhz * 1e3),
            if cycles <= budget { "fits" } else { "" }
        );
    }
}

/// The firmware's stack high-water mark after its heaviest work.
fn print_stack(run: &qemu::FirmwareRun) -> Result<()> {
    let m = run.stack.context("the firmware printed no STACK line")?;
    println!(
        "stack high-water mark after the heaviest work: {} of {} bytes ({:.0} %)",
        m.used,
        m.size,
        100.0 * m.used as f64 / m.size.max(1) as f64
    );
    Ok(())
}

/// The firmware's predictions on the probe inputs, checked against the x86 build bit for bit.
fn print_predictions(img: &ModelImage<'_>, run: &qemu::FirmwareRun) -> Result<()> {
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
    golden::compare(img, &run.reports)?;
    println!(
        "all {} predictions ({} numbers) are bit-identical to the x86 build of pacoh-core",
        run.reports.len(),
        run.reports.iter().map(|r| r.mean.len() * 2).sum::<usize>()
    );
    Ok(())
}

/// The SAC actor's probe actions (checked bit for bit) and its instruction count.
fn print_actor(img: &ModelImage<'_>, run: &qemu::FirmwareRun) -> Result<()> {
    golden::compare_actions(img, &run.actions)?;
    println!(
        "actor: all {} probe actions bit-identical to the x86 build of pacoh-core",
        run.actions.len()
    );
    let a = run
        .actor
        .as_ref()
        .context("the firmware printed no ACTOR line")?;
    let instr = a.instructions();
    println!(
        "SAC policy step on the device ({}×{} {}, {} MACs): {:.0} instructions ({:.2} per MAC); {:.3} ms at 168 MHz and 1 instruction per cycle",
        a.depth,
        a.width,
        a.activation,
        a.macs,
        instr,
        instr / a.macs as f64,
        instr / 168e3
    );
    Ok(())
}

/// The timed iCEM configurations: planned actions checked bit for bit, instructions against the 30 Hz budget.
fn print_plans(
    target: pacoh_core::device::presets::McuTarget,
    img: &ModelImage<'_>,
    run: &qemu::FirmwareRun,
    b: &qemu::Bench,
) -> Result<()> {
    let plans = &run.plans;
    // The device's planned actions must be the host's, bit for bit, for every timed configuration.
    golden::compare_plans(img, plans, &run.block_plans)?;
    // Instructions per forward in the planner's block.
    let per_forward = run
        .blocks
        .iter()
        .find(|k| k.size == plans[0].block)
        .map_or(b.ensemble_instructions(), |k| {
            k.instructions_per_input(b.empty_ticks)
        });
    // At one instruction per cycle (the cycle estimates of the profile run follow).
    let budget = target.control_budget_cycles() as f64;
    let khz = target.clock_hz() as f64 / 1e3;
    println!(
        "iCEM control steps on the {} ({} planned dims, optimistic, {} particles, the ensemble in blocks of {}), planned actions bit-identical to the x86 build; \
         ms at {:.0} MHz assuming 1 instruction per cycle; the 30 Hz budget is {:.1} ms = {budget:.0} instructions:",
        target.name(),
        plans[0].dim,
        b.particles,
        plans[0].block,
        khz / 1e3,
        budget / khz
    );
    for p in &run.block_plans {
        println!(
            "  the compact step in blocks of {}: {} instructions ({:.2}× the blocks of {})",
            p.block,
            p.instructions(),
            p.instructions() as f64 / plans[0].instructions() as f64,
            plans[0].block
        );
    }
    println!(
        "  {:>10} {:>7} {:>10} {:>6} {:>9} {:>13} {:>9} {:>8} {:>7}",
        "population",
        "horizon",
        "iterations",
        "elites",
        "forwards",
        "instructions",
        "forwards%",
        "ms",
        "30 Hz"
    );
    for p in plans {
        let instr = p.instructions() as f64;
        println!(
            "  {:>10} {:>7} {:>10} {:>6} {:>9} {:>13.0} {:>8.0}% {:>8.1} {:>7}",
            p.population,
            p.horizon,
            p.iterations,
            p.elites,
            p.forwards,
            instr,
            100.0 * p.forwards as f64 * per_forward / instr,
            instr / khz,
            if instr <= budget { "fits" } else { "no" }
        );
    }
    match plans
        .iter()
        .filter(|p| p.instructions() as f64 <= budget)
        .max_by_key(|p| p.forwards)
    {
        Some(p) => println!(
            "largest timed configuration within 30 Hz (by model steps): population {}, horizon {}, {} iteration(s), {} elites: {} instructions ({:.0} % of the budget)",
            p.population,
            p.horizon,
            p.iterations,
            p.elites,
            p.instructions(),
            100.0 * p.instructions() as f64 / budget
        ),
        None => println!("no timed configuration fits 30 Hz"),
    }
    // The serial-link firmware (2×32 ensembles only) plans with its target's device plan.
    let device = target.device_plan();
    if img.arch().width == 32
        && let Some(p) = plans.iter().find(|p| {
            [p.population, p.horizon, p.iterations, p.elites]
                == [
                    device.population,
                    device.horizon,
                    device.iterations,
                    device.elites,
                ]
                .map(|v| v as u64)
        })
    {
        println!(
            "the firmware's control loop plans with population {}, horizon {}, {} iteration(s) (its McuTarget::device_plan): {} instructions, {:.0} % of the budget",
            p.population,
            p.horizon,
            p.iterations,
            p.instructions(),
            100.0 * p.instructions() as f64 / budget
        );
    }
    Ok(())
}
