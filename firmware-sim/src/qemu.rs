//! Running the real Cortex-M4F firmware (`firmware-sim/firmware`) under `qemu-system-arm`.
//!
//! [`build_firmware`] builds the firmware for one of the car presets (each in its own target directory, so
//! switching between them does not rebuild); [`run`] boots it on `-machine mps2-an386 -cpu cortex-m4` with
//! the image "flashed" into the model slot by QEMU's generic loader, under `-icount shift=0` (one
//! instruction per virtual nanosecond, so the firmware's SysTick readings count instructions: 40 per tick at
//! the board's 25 MHz), with a wall-clock timeout so that a hang can never stall a caller. [`FirmwareRun`]
//! holds what the firmware printed, parsed.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use pacoh_core::device::presets::{McuTarget, Preset};
use pacoh_core::device::probe::{Report, parse_report};

/// Address of the firmware's model slot (`MODEL_SLOT` in the firmware, the region after `FLASH` in its
/// `memory.x`).
pub const MODEL_SLOT_ADDR: u32 = 0x000C_0000;
/// Size of the model slot in bytes.
pub const MODEL_SLOT_LEN: usize = 256 * 1024;
/// Probe inputs the firmware reports (its `PROBES`).
pub const PROBES: usize = 16;
/// Instructions per SysTick tick under `-icount shift=0` on mps2-an386 (25 MHz core clock, 1 ns per
/// instruction); the firmware's calibration loop checks it on every run.
pub const INSTRUCTIONS_PER_TICK: u64 = 40;

/// The firmware package's directory.
pub fn firmware_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("firmware")
}

/// Code generation choices for the firmware build.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Codegen {
    /// LLVM's Cortex-M4 cost model: multiply and add as separate `VMUL.F32` + `VADD.F32` (2 cycles on the
    /// M4, against 3 for `VMLA.F32`). The shipped default.
    #[default]
    M4Default,
    /// `-slowfpvmlx` switched off: LLVM emits `VMLA.F32` (multiply-accumulate, not fused, so the results are
    /// the same bits): fewer instructions, more cycles on real M4 silicon.
    Vmla,
}

impl Codegen {
    fn rustflags(self, target: McuTarget) -> String {
        let cpu = match target {
            McuTarget::CortexM4F => "cortex-m4",
            McuTarget::CortexM7 => "cortex-m7",
        };
        let extra = match self {
            Codegen::M4Default => "",
            Codegen::Vmla => " -C target-feature=-slowfpvmlx",
        };
        format!("-C link-arg=-Tlink.x -C target-cpu={cpu}{extra}")
    }

    fn name(self) -> &'static str {
        match self {
            Codegen::M4Default => "m4",
            Codegen::Vmla => "vmla",
        }
    }
}

/// Builds the Cortex-M4F firmware for `preset` (release profile) and returns the ELF's path.
pub fn build_firmware(preset: Preset, codegen: Codegen) -> Result<PathBuf> {
    build(McuTarget::CortexM4F, preset, codegen, false)
}

/// Builds the firmware for `target` and `preset` (release profile) and returns the ELF's path.
pub fn build_firmware_for(target: McuTarget, preset: Preset, codegen: Codegen) -> Result<PathBuf> {
    build(target, preset, codegen, false)
}

/// Builds the Cortex-M4F serial-link firmware (feature `serial-link`: the protocol on UART0, see
/// [`crate::hil`]).
pub fn build_link_firmware(preset: Preset) -> Result<PathBuf> {
    build(McuTarget::CortexM4F, preset, Codegen::M4Default, true)
}

/// Builds the serial-link firmware for `target`.
pub fn build_link_firmware_for(target: McuTarget, preset: Preset) -> Result<PathBuf> {
    build(target, preset, Codegen::M4Default, true)
}

/// The QEMU machine of `target`: `-machine`/`-cpu` arguments for [`run_on`] and [`profile_on`].
pub fn machine(target: McuTarget) -> &'static [&'static str; 4] {
    match target {
        McuTarget::CortexM4F => &MPS2_AN386,
        McuTarget::CortexM7 => &MPS2_AN500,
    }
}

fn build(target: McuTarget, preset: Preset, codegen: Codegen, link: bool) -> Result<PathBuf> {
    let dir = firmware_dir();
    let m7 = target == McuTarget::CortexM7;
    let target_dir = dir.join("target").join(format!(
        "{}-{}{}{}",
        preset.name,
        codegen.name(),
        if m7 { "-m7" } else { "" },
        if link { "-link" } else { "" }
    ));
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let mut cmd = Command::new(cargo);
    cmd.current_dir(&dir)
        .args(["build", "--release", "--quiet", "--target-dir"])
        .arg(&target_dir);
    let mut features = Vec::new();
    if preset.width == 64 {
        features.push("width64");
    }
    if link {
        features.push("serial-link");
    }
    if m7 {
        features.push("cortex-m7");
    }
    if !features.is_empty() {
        cmd.args(["--features", &features.join(",")]);
    }
    // The caller may itself run under cargo: its settings are for the host build, not this one.
    for var in [
        "CARGO_TARGET_DIR",
        "CARGO_BUILD_TARGET",
        "CARGO_ENCODED_RUSTFLAGS",
        "CARGO_BUILD_RUSTFLAGS",
        "RUSTC_WRAPPER",
        "CARGO_MAKEFLAGS",
    ] {
        cmd.env_remove(var);
    }
    cmd.env("RUSTFLAGS", codegen.rustflags(target));
    let status = cmd
        .status()
        .context("cannot run cargo to build the firmware")?;
    if !status.success() {
        bail!(
            "building the firmware failed ({status}); is the target installed? run `rustup target add thumbv7em-none-eabihf`"
        );
    }
    let elf = target_dir
        .join("thumbv7em-none-eabihf")
        .join("release")
        .join("pacoh-firmware");
    if !elf.is_file() {
        bail!("firmware build produced no {}", elf.display());
    }
    Ok(elf)
}

/// The SysTick measurements the firmware prints on its `BENCH` line.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Bench {
    /// Repetitions of each timed loop.
    pub reps: u64,
    /// Instructions of the calibration loop.
    pub calib_instructions: u64,
    /// Ticks of the calibration loop.
    pub calib_ticks: u64,
    /// Ticks of an empty timed loop (overhead).
    pub empty_ticks: u64,
    /// Ticks of `reps` ensemble forwards (all particles, normalisation, mean and std).
    pub ensemble_ticks: u64,
    /// Ticks of `reps` forwards of one particle's MLP.
    pub mlp_ticks: u64,
    /// Multiply-accumulates of one particle's forward.
    pub macs_per_particle: u64,
    /// Particles.
    pub particles: u64,
}

impl Bench {
    fn instructions(&self, ticks: u64) -> f64 {
        (ticks.saturating_sub(self.empty_ticks) * INSTRUCTIONS_PER_TICK) as f64 / self.reps as f64
    }

    /// Instructions per ensemble forward.
    pub fn ensemble_instructions(&self) -> f64 {
        self.instructions(self.ensemble_ticks)
    }

    /// Instructions per single-particle MLP forward.
    pub fn mlp_instructions(&self) -> f64 {
        self.instructions(self.mlp_ticks)
    }

    /// Instructions per multiply-accumulate of the whole ensemble forward.
    pub fn ensemble_instructions_per_mac(&self) -> f64 {
        self.ensemble_instructions() / (self.macs_per_particle * self.particles) as f64
    }

    /// Instructions per multiply-accumulate of one particle's MLP.
    pub fn mlp_instructions_per_mac(&self) -> f64 {
        self.mlp_instructions() / self.macs_per_particle as f64
    }

    fn parse(line: &str) -> Option<Bench> {
        let mut t = line.split_ascii_whitespace();
        if t.next()? != "BENCH" {
            return None;
        }
        let mut fields = std::collections::HashMap::new();
        while let (Some(k), Some(v)) = (t.next(), t.next()) {
            fields.insert(k, v.parse::<u64>().ok()?);
        }
        let f = |k: &str| fields.get(k).copied();
        Some(Bench {
            reps: f("reps")?,
            calib_instructions: f("calib_instructions")?,
            calib_ticks: f("calib_ticks")?,
            empty_ticks: f("empty_ticks")?,
            ensemble_ticks: f("ensemble_ticks")?,
            mlp_ticks: f("mlp_ticks")?,
            macs_per_particle: f("macs_per_particle")?,
            particles: f("particles")?,
        })
    }
}

/// What one firmware run printed, parsed.
#[derive(Clone, Debug)]
pub struct FirmwareRun {
    /// Whether QEMU exited with status 0 (the firmware's semihosting `EXIT_SUCCESS`).
    pub success: bool,
    /// Everything the firmware printed (stdout then stderr).
    pub output: String,
    /// `(code, message)` of an `ERR` line: the firmware refused the image.
    pub error: Option<(String, String)>,
    /// The prediction reports, in probe order.
    pub reports: Vec<Report>,
    /// The `BENCH` line.
    pub bench: Option<Bench>,
    /// The `PLAN` lines: the compact planner's control step, then the sweep
    /// ([`pacoh_core::device::presets::TIMED_PLANS`]), in the firmware's block.
    pub plans: Vec<PlanBench>,
    /// The `BPLAN` lines: the compact planner's control step again in the other blocks (1, then 2).
    pub block_plans: Vec<PlanBench>,
    /// The `BLOCK` lines: the ensemble forward on blocks of 2 and 4 inputs.
    pub blocks: Vec<BlockBench>,
    /// The `STACK` line: the stack's high-water mark after the heaviest work.
    pub stack: Option<StackMark>,
    /// The actor's actions on the probe observations (`ACT` lines), bit patterns, in probe order.
    pub actions: Vec<[u32; 2]>,
    /// The `ACTOR` line (images with a SAC actor).
    pub actor: Option<ActorBench>,
    /// The `GRBAL` line (GrBAL images): the adaptation step alone.
    pub grbal: Option<GrbalBench>,
    /// The `GPLAN` lines (GrBAL images): one control step (adapt + greedy plan) per
    /// [`pacoh_core::device::presets::TIMED_PLANS`] entry, with the points and the adapted weights' CRC.
    pub grbal_plans: Vec<(PlanBench, GrbalBench)>,
}

/// GrBAL's adaptation on the device, as the firmware's `GRBAL` line (or a `GPLAN` line's extra fields)
/// reports it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct GrbalBench {
    /// SysTick ticks (of the adaptation alone on a `GRBAL` line, of adapt + plan on a `GPLAN` line).
    pub ticks: u64,
    /// Points of the window adapted on.
    pub points: u64,
    /// CRC-32C of the adapted weights' little-endian bytes.
    pub crc: u32,
}

impl GrbalBench {
    /// Instructions.
    pub fn instructions(&self) -> u64 {
        self.ticks * INSTRUCTIONS_PER_TICK
    }
}

/// The `key value` fields of a line starting with `tag` (hexadecimal values for `crc` and the two of
/// `action`, decimal otherwise); `None` for another line or a field that does not parse.
fn fields(line: &str, tag: &str) -> Option<(std::collections::HashMap<String, u64>, [u32; 2])> {
    let mut t = line.split_ascii_whitespace();
    if t.next()? != tag {
        return None;
    }
    let mut fields = std::collections::HashMap::new();
    let mut action = [0u32; 2];
    while let Some(k) = t.next() {
        match k {
            "action" => {
                for a in &mut action {
                    *a = u32::from_str_radix(t.next()?, 16).ok()?;
                }
            }
            "crc" => {
                fields.insert(k.to_string(), u64::from_str_radix(t.next()?, 16).ok()?);
            }
            _ => {
                fields.insert(k.to_string(), t.next()?.parse::<u64>().ok()?);
            }
        }
    }
    Some((fields, action))
}

fn parse_grbal(line: &str) -> Option<GrbalBench> {
    let (f, _) = fields(line, "GRBAL")?;
    Some(GrbalBench {
        ticks: *f.get("ticks")?,
        points: *f.get("points")?,
        crc: u32::try_from(*f.get("crc")?).ok()?,
    })
}

fn parse_grbal_plan(line: &str) -> Option<(PlanBench, GrbalBench)> {
    let (f, action) = fields(line, "GPLAN")?;
    let plan = PlanBench::from_fields(&f, action)?;
    let g = GrbalBench {
        ticks: plan.ticks,
        points: *f.get("points")?,
        crc: u32::try_from(*f.get("crc")?).ok()?,
    };
    Some((plan, g))
}

/// One SAC policy step on the device, as the firmware's `ACTOR` line reports it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ActorBench {
    /// SysTick ticks of `reps` policy steps.
    pub ticks: u64,
    /// Ticks of an empty loop of `reps` iterations (subtracted).
    pub empty_ticks: u64,
    /// Repetitions.
    pub reps: u64,
    /// Hidden width.
    pub width: u64,
    /// Hidden layers.
    pub depth: u64,
    /// Multiply-accumulates of one forward.
    pub macs: u64,
    /// Hidden activation.
    pub activation: String,
}

impl ActorBench {
    /// Instructions of one policy step (observation standardisation, network, `tanh` squashing).
    pub fn instructions(&self) -> f64 {
        (self.ticks.saturating_sub(self.empty_ticks) * INSTRUCTIONS_PER_TICK) as f64
            / self.reps.max(1) as f64
    }

    fn parse(line: &str) -> Option<ActorBench> {
        let mut t = line.split_ascii_whitespace();
        if t.next()? != "ACTOR" {
            return None;
        }
        let mut fields = std::collections::HashMap::new();
        while let (Some(k), Some(v)) = (t.next(), t.next()) {
            fields.insert(k, v);
        }
        let f = |k: &str| fields.get(k).and_then(|v| v.parse::<u64>().ok());
        Some(ActorBench {
            ticks: f("ticks")?,
            empty_ticks: f("empty_ticks")?,
            reps: f("reps")?,
            width: f("width")?,
            depth: f("depth")?,
            macs: f("macs")?,
            activation: fields.get("activation")?.to_string(),
        })
    }
}

/// Parses an `ACT k a₀ a₁` line.
fn parse_act(line: &str) -> Option<(u32, [u32; 2])> {
    let mut t = line.split_ascii_whitespace();
    if t.next()? != "ACT" {
        return None;
    }
    let k = t.next()?.parse().ok()?;
    let a0 = u32::from_str_radix(t.next()?, 16).ok()?;
    let a1 = u32::from_str_radix(t.next()?, 16).ok()?;
    Some((k, [a0, a1]))
}

/// The stack the probe firmware may use at most (its `STACK` line after the compact planner, the
/// actor and GrBAL's adaptation; the tests hold every probe build to it): a quarter of the M4F board's
/// 192 KiB of RAM.
pub const PROBE_STACK_BUDGET: u64 = 48 * 1024;
/// The stack the serial-link firmware may use at most (its control loop holds the log ring, the planner's
/// and GrBAL's storage): 112 KiB of the 192 KiB of RAM.
pub const LINK_STACK_BUDGET: u64 = 112 * 1024;

/// The stack's high-water mark since boot, as the firmware's `STACK` line reports it (the firmware paints
/// the stack at boot and reads the lowest word written).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StackMark {
    /// Bytes of stack written since boot.
    pub used: u64,
    /// Bytes the stack has (from the end of the static data to the top of RAM).
    pub size: u64,
}

impl StackMark {
    /// Parses a `STACK used N size M` line.
    pub fn parse(line: &str) -> Option<StackMark> {
        let (f, _) = fields(line, "STACK")?;
        Some(StackMark {
            used: *f.get("used")?,
            size: *f.get("size")?,
        })
    }
}

/// The ensemble forward on a block of inputs ([`pacoh_core::Ensemble::predict_block`]), as the firmware's
/// `BLOCK` line reports it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BlockBench {
    /// Inputs per block.
    pub size: u64,
    /// Blocks timed.
    pub reps: u64,
    /// SysTick ticks of the `reps` blocks.
    pub ticks: u64,
}

impl BlockBench {
    /// Instructions per input (one ensemble forward's share of a block), the empty loop's `empty_ticks`
    /// subtracted.
    pub fn instructions_per_input(&self, empty_ticks: u64) -> f64 {
        (self.ticks.saturating_sub(empty_ticks) * INSTRUCTIONS_PER_TICK) as f64
            / (self.reps * self.size).max(1) as f64
    }

    fn parse(line: &str) -> Option<BlockBench> {
        let (f, _) = fields(line, "BLOCK")?;
        Some(BlockBench {
            size: *f.get("size")?,
            reps: *f.get("reps")?,
            ticks: *f.get("ticks")?,
        })
    }
}

/// One iCEM control step on the device, as the firmware's `PLAN` line reports it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PlanBench {
    /// SysTick ticks of the control step.
    pub ticks: u64,
    /// Ensemble forward passes it made.
    pub forwards: u64,
    /// Population at the first iteration.
    pub population: u64,
    /// Horizon.
    pub horizon: u64,
    /// Iterations.
    pub iterations: u64,
    /// Elites.
    pub elites: u64,
    /// Planned dimensions.
    pub dim: u64,
    /// Inputs per ensemble block the planner evaluated (1 on lines that do not say).
    pub block: u64,
    /// The action's bit patterns.
    pub action: [u32; 2],
}

impl PlanBench {
    /// Instructions of the control step.
    pub fn instructions(&self) -> u64 {
        self.ticks * INSTRUCTIONS_PER_TICK
    }

    fn parse(line: &str, tag: &str) -> Option<PlanBench> {
        let (fields, action) = fields(line, tag)?;
        Self::from_fields(&fields, action)
    }

    fn from_fields(
        fields: &std::collections::HashMap<String, u64>,
        action: [u32; 2],
    ) -> Option<PlanBench> {
        let f = |k: &str| fields.get(k).copied();
        Some(PlanBench {
            ticks: f("ticks")?,
            forwards: f("forwards")?,
            population: f("population")?,
            horizon: f("horizon")?,
            iterations: f("iterations")?,
            elites: f("elites")?,
            dim: f("dim")?,
            block: f("block").unwrap_or(1),
            action,
        })
    }
}

impl FirmwareRun {
    fn parse(success: bool, output: String) -> FirmwareRun {
        let mut run = FirmwareRun {
            success,
            error: None,
            reports: Vec::new(),
            bench: None,
            plans: Vec::new(),
            block_plans: Vec::new(),
            blocks: Vec::new(),
            stack: None,
            actions: Vec::new(),
            actor: None,
            grbal: None,
            grbal_plans: Vec::new(),
            output: String::new(),
        };
        for line in output.lines() {
            if let Some(rest) = line.strip_prefix("ERR ") {
                let (code, msg) = rest.split_once(' ').unwrap_or((rest, ""));
                run.error = Some((code.to_string(), msg.to_string()));
            } else if let Some(r) = parse_report(line) {
                run.reports.push(r);
            } else if let Some(b) = Bench::parse(line) {
                run.bench = Some(b);
            } else if let Some(p) = PlanBench::parse(line, "PLAN") {
                run.plans.push(p);
            } else if let Some(p) = PlanBench::parse(line, "BPLAN") {
                run.block_plans.push(p);
            } else if let Some(b) = BlockBench::parse(line) {
                run.blocks.push(b);
            } else if let Some(m) = StackMark::parse(line) {
                run.stack = Some(m);
            } else if let Some(a) = ActorBench::parse(line) {
                run.actor = Some(a);
            } else if let Some(g) = parse_grbal(line) {
                run.grbal = Some(g);
            } else if let Some(p) = parse_grbal_plan(line) {
                run.grbal_plans.push(p);
            } else if let Some((k, a)) = parse_act(line)
                && k as usize == run.actions.len()
            {
                run.actions.push(a);
            }
        }
        run.output = output;
        run
    }
}

/// One kernel of the firmware's profile mode: its `PROF` line and its share of QEMU's trace.
#[derive(Clone, Debug)]
pub struct KernelProfile {
    /// Name (`mlp-b1`, `mlp-b2`, `mlp-b4`, `ensemble-b1`, `ensemble-b4`, `control-step`; for an image
    /// with its integer copy also `mlp-i16` (SMLAD), `mlp-i16-portable`, `ensemble-i16`, `control-step-i16`).
    pub name: String,
    /// SysTick ticks of the kernel between its marks (the firmware's own count).
    pub ticks: u64,
    /// Multiply-adds of the network layers it computes (0 for the control step).
    pub macs: u64,
    /// Its segment of the trace: instructions, estimated cycles, hottest block.
    pub segment: crate::cycles::Segment,
}

/// The firmware's profile run: every kernel, and the control step's planner configuration.
#[derive(Clone, Debug)]
pub struct Profile {
    /// The kernels in the order the firmware ran them.
    pub kernels: Vec<KernelProfile>,
    /// `(population, horizon, iterations, forwards)` of the profiled control step.
    pub plan: Option<[u64; 4]>,
    /// The integer copy's first particle's outputs on the profile's probe input through SMLAD (`QOUT`
    /// line, bit patterns), for an image with its integer copy.
    pub quant_out: Option<Vec<u32>>,
    /// Whether the portable kernel gave the same bits as SMLAD on the device (the `QOUT` line's last word).
    pub quant_kernels_agree: Option<bool>,
    /// The integer control step's action (bit patterns) and ensemble forwards (`QPLAN` line).
    pub quant_plan: Option<([u32; 2], u64)>,
}

/// Runs `elf` in its profile mode with `image` in the model slot under QEMU's execution trace (on
/// `machine`, as [`run_on`]) and prices every kernel's instructions ([`crate::cycles`]).
pub fn profile_on(
    machine: &[&str],
    elf: &Path,
    image: &Path,
    timeout: Duration,
) -> Result<Profile> {
    let mark = crate::elf::symbol(
        &std::fs::read(elf).with_context(|| format!("cannot read {}", elf.display()))?,
        "pacoh_profile_mark",
    )?;
    let dir = tempfile::tempdir()?;
    let log = dir.path().join("trace.log");
    let run = run_with(
        machine,
        elf,
        Some(image),
        timeout,
        &[
            "-semihosting-config",
            "enable=on,target=native,arg=pacoh-firmware,arg=profile",
            "-d",
            "in_asm,exec,nochain",
            "-D",
            log.to_str().context("temporary path is not UTF-8")?,
        ],
    )?;
    if let Some((code, msg)) = &run.error {
        bail!("the firmware refused the image: {code}: {msg}");
    }
    if !run.success {
        bail!("the profile run failed:\n{}", run.output.trim_end());
    }
    let file = std::fs::File::open(&log).context("QEMU wrote no trace")?;
    let segments = crate::cycles::analyse(std::io::BufReader::new(file), mark)?;
    let mut kernels = Vec::new();
    let mut plan = None;
    let mut quant_out = None;
    let mut quant_kernels_agree = None;
    let mut quant_plan = None;
    for line in run.output.lines() {
        let mut t = line.split_ascii_whitespace();
        match t.next() {
            Some("QOUT") => {
                let words: Vec<&str> = t.collect();
                let (agree, bits) = words.split_last().context("empty QOUT line")?;
                quant_kernels_agree = Some(*agree == "same");
                quant_out = Some(
                    bits.iter()
                        .map(|v| u32::from_str_radix(v, 16))
                        .collect::<Result<Vec<_>, _>>()
                        .context("malformed QOUT line")?,
                );
            }
            Some("QPLAN") => {
                let w: Vec<&str> = t.collect();
                let parsed = match w.as_slice() {
                    [a, b, "forwards", f] => Some((
                        [u32::from_str_radix(a, 16)?, u32::from_str_radix(b, 16)?],
                        f.parse::<u64>()?,
                    )),
                    _ => None,
                };
                quant_plan = Some(parsed.context("malformed QPLAN line")?);
            }
            Some("PROF") => {
                let k: usize = t.next().context("PROF line without index")?.parse()?;
                let name = t.next().context("PROF line without name")?.to_string();
                let (f, _) = fields(&format!("PROF {}", t.collect::<Vec<_>>().join(" ")), "PROF")
                    .context("malformed PROF line")?;
                let segment = segments
                    .get(k)
                    .cloned()
                    .with_context(|| format!("no trace segment for kernel {k} ({name})"))?;
                kernels.push(KernelProfile {
                    name,
                    ticks: *f.get("ticks").context("PROF line without ticks")?,
                    macs: *f.get("macs").context("PROF line without macs")?,
                    segment,
                });
            }
            Some("PROFPLAN") => {
                let (f, _) = fields(line, "PROFPLAN").context("malformed PROFPLAN line")?;
                let g = |k: &str| f.get(k).copied().unwrap_or(0);
                plan = Some([
                    g("population"),
                    g("horizon"),
                    g("iterations"),
                    g("forwards"),
                ]);
            }
            _ => {}
        }
    }
    if kernels.len() != segments.len() {
        bail!(
            "{} PROF lines but {} trace segments",
            kernels.len(),
            segments.len()
        );
    }
    Ok(Profile {
        kernels,
        plan,
        quant_out,
        quant_kernels_agree,
        quant_plan,
    })
}

/// The board the Cortex-M4F firmware is built for: MPS2 AN386, a Cortex-M4 with FPU.
pub const MPS2_AN386: [&str; 4] = ["-machine", "mps2-an386", "-cpu", "cortex-m4"];
/// The board the Cortex-M7 firmware is built for: MPS2 AN500, a Cortex-M7 (the same memory map and UART).
pub const MPS2_AN500: [&str; 4] = ["-machine", "mps2-an500", "-cpu", "cortex-m7"];

/// Boots `elf` under QEMU with `image` (if any) in the model slot and waits at most `timeout`.
pub fn run(elf: &Path, image: Option<&Path>, timeout: Duration) -> Result<FirmwareRun> {
    run_on(&MPS2_AN386, elf, image, timeout)
}

/// [`run`] on another QEMU machine (`machine` holds the `-machine`/`-cpu` arguments), e.g. to check that
/// the firmware fails cleanly where it cannot run.
pub fn run_on(
    machine: &[&str],
    elf: &Path,
    image: Option<&Path>,
    timeout: Duration,
) -> Result<FirmwareRun> {
    run_with(
        machine,
        elf,
        image,
        timeout,
        &["-semihosting-config", "enable=on,target=native"],
    )
}

/// [`run_on`] with `extra` QEMU arguments (the semihosting configuration among them).
fn run_with(
    machine: &[&str],
    elf: &Path,
    image: Option<&Path>,
    timeout: Duration,
    extra: &[&str],
) -> Result<FirmwareRun> {
    let mut cmd = Command::new("qemu-system-arm");
    cmd.args(machine);
    cmd.args([
        "-nographic",
        "-monitor",
        "none",
        "-serial",
        "none",
        "-icount",
        "shift=0",
    ]);
    cmd.args(extra);
    if let Some(img) = image {
        let len = std::fs::metadata(img)
            .with_context(|| format!("cannot read {}", img.display()))?
            .len();
        if len as usize > MODEL_SLOT_LEN {
            bail!(
                "{} is {len} bytes, larger than the {MODEL_SLOT_LEN}-byte model slot",
                img.display()
            );
        }
        cmd.arg("-device").arg(format!(
            "loader,file={},addr={MODEL_SLOT_ADDR:#x}",
            img.display()
        ));
    }
    cmd.arg("-kernel").arg(elf);
    cmd.stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let mut child = cmd
        .spawn()
        .context("cannot start qemu-system-arm (install it: apt-get install -y qemu-system-arm)")?;
    let mut stdout = child.stdout.take().context("no QEMU stdout")?;
    let mut stderr = child.stderr.take().context("no QEMU stderr")?;
    let out_reader = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = stdout.read_to_string(&mut s);
        s
    });
    let err_reader = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = stderr.read_to_string(&mut s);
        s
    });
    let start = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait()? {
            break status;
        }
        if start.elapsed() > timeout {
            let _ = child.kill();
            let _ = child.wait();
            bail!(
                "the firmware did not finish within {:.0} s (hang?); QEMU killed",
                timeout.as_secs_f64()
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let mut output = out_reader.join().unwrap_or_default();
    output += &err_reader.join().unwrap_or_default();
    Ok(FirmwareRun::parse(status.success(), output))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_firmware_output() {
        let out = "pacoh-firmware: expects x\nP 0 m 3f800000 s 00000000 a -\n\
                   BENCH reps 10 calib_instructions 200000 calib_ticks 5000 empty_ticks 2 ensemble_ticks 1002 \
                   mlp_ticks 102 macs_per_particle 100 particles 4\n";
        let run = FirmwareRun::parse(true, out.to_string());
        assert_eq!(run.reports.len(), 1);
        let b = run.bench.unwrap();
        assert_eq!(b.ensemble_instructions(), 4000.0);
        assert_eq!(b.mlp_instructions_per_mac(), 4.0);
        assert_eq!(b.ensemble_instructions_per_mac(), 10.0);
        let bad = FirmwareRun::parse(false, "ERR crc-mismatch CRC mismatch: x\n".into());
        assert_eq!(
            bad.error,
            Some(("crc-mismatch".into(), "CRC mismatch: x".into()))
        );
    }
}
