//! `pacoh build-image`, `inspect` and `predict`: model images for the car's firmware, from a posterior (and a
//! SAC policy) or at random, their validation and summary, and a prediction with the firmware's own code.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Args;
use pacoh_core::ModelImage;
use pacoh_core::device::presets::{McuTarget, PRESETS, Preset};
use pacoh_core::image::format::{GrbalSpec, SECTION_ALEATORIC, SECTION_ENSEMBLE, SECTION_GRBAL};
use serde_json::json;

use pacoh_core::files::shorten;
use pacoh_core::files::{read_file, write_atomically};
use pacoh_learn::formats::{export, images, model_file};
use pacoh_learn::numerics::net::ActivationName as ActivationArg;

/// The options of `pacoh build-image`.
#[derive(Debug, Args)]
pub struct BuildImageArgs {
    /// A posterior file from `pacoh adapt` (its particles, normalisation and likelihood stds), or a GrBAL
    /// network file from `pacoh grbal-train` (format version 3: the network, α and M; the car adapts it on
    /// its last M transitions before every step).
    #[arg(long, conflicts_with = "random", required_unless_present = "random")]
    pub model: Option<PathBuf>,
    /// With --model: a policy file from `pacoh train-policy`; its actor goes into the image (format
    /// version 2) and the car runs it instead of planning. It must fit the model (observations → actions).
    #[arg(long, requires = "model")]
    pub policy: Option<PathBuf>,
    /// Draw the weights at random (Glorot-uniform, independently per particle).
    #[arg(long)]
    pub random: bool,
    /// With --random: seed of the random weights (the same seed always gives the same image).
    #[arg(long, default_value_t = 0, conflicts_with = "model")]
    pub seed: u64,
    /// With --random: one of the firmware's architectures, car-2x32 or car-2x64 (two hidden layers of
    /// 32 or 64 units).
    #[arg(long, default_value = "car-2x32", conflicts_with = "model")]
    pub arch: String,
    /// With --random: hidden-layer activation.
    #[arg(long, value_enum, default_value = "relu", conflicts_with = "model")]
    pub activation: ActivationArg,
    /// With --random: also store a constant aleatoric std (normalised units, > 0) for every particle
    /// and output.
    #[arg(long, allow_negative_numbers = true, conflicts_with = "model")]
    pub aleatoric_std: Option<f32>,
    /// Add the ensemble's 16-bit integer copy (format version 4; ReLU car presets, planning images): the
    /// car then plans on it with its DSP multiply-adds (`SMLAD`). Its activation ranges are calibrated on
    /// the inputs of --calibrate and on synthetic inputs within ±2.5 standard deviations, padded twofold
    /// (so the input's range is at least ±5 standard deviations); values beyond them saturate. Refused, naming the particle and the layer,
    /// where a layer's 32-bit accumulators cannot hold its range.
    #[arg(long)]
    pub integer: bool,
    /// With --integer: transition data (files or folders, as `pacoh adapt --data`; e.g. the data the
    /// posterior was adapted on) whose inputs calibrate the integer copy's ranges.
    #[arg(long, requires = "integer", value_name = "DATA")]
    pub calibrate: Vec<PathBuf>,
    /// Name the microcontroller target whose planning preset the image is meant for (`cortex-m4f` or
    /// `cortex-m7`): the other target's firmware refuses it (`target-mismatch`). Without it any firmware
    /// takes the image.
    #[arg(long, value_name = "TARGET")]
    pub target: Option<String>,
    /// Output file (written atomically: nothing is left behind on failure).
    #[arg(long)]
    pub out: PathBuf,
    /// Replace an existing image (never the model or policy it is built from).
    #[arg(long)]
    pub force: bool,
}

/// The options of `pacoh inspect`.
#[derive(Debug, Args)]
pub struct InspectArgs {
    /// The image, priors or posterior file.
    pub file: PathBuf,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

/// The options of `pacoh predict`.
#[derive(Debug, Args)]
pub struct PredictArgs {
    /// The image file.
    pub file: PathBuf,
    /// Comma-separated input values: the state then the action (s1,…,s6,a1,a2 for the car).
    #[arg(long, allow_hyphen_values = true)]
    pub input: String,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

/// Runs `pacoh build-image`.
pub fn build_image(a: &BuildImageArgs) -> Result<()> {
    let inputs: Vec<&Path> = a
        .model
        .iter()
        .chain(&a.policy)
        .chain(&a.calibrate)
        .map(PathBuf::as_path)
        .collect();
    crate::commands::check_outputs(&inputs, a.force, &[&a.out])?;
    let target = a
        .target
        .as_deref()
        .map(|name| {
            McuTarget::by_name(name).with_context(|| {
                format!(
                    "unknown --target {name:?}; the firmware is built for {}",
                    McuTarget::ALL.map(McuTarget::name).join(", ")
                )
            })
        })
        .transpose()?;
    let integer = a
        .integer
        .then(|| calibration_inputs(&a.calibrate))
        .transpose()?;
    let finish = |bytes: Vec<u8>| -> Result<Vec<u8>> {
        let bytes = maybe_integer(bytes, integer.as_deref())?;
        match target {
            None => Ok(bytes),
            Some(t) => with_target(&bytes, t),
        }
    };
    match &a.model {
        Some(model) => from_posterior(model, a.policy.as_deref(), &finish, &a.out),
        None => random_image(a, &finish),
    }
}

/// `bytes` naming `target` as the microcontroller it is meant for.
fn with_target(bytes: &[u8], target: McuTarget) -> Result<Vec<u8>> {
    let img = ModelImage::parse(bytes)?;
    export::reencode(&img, img.quant(), Some(target.code()))
}

/// `; meant for the <target>` when the image names one.
fn target_note(image: &ModelImage<'_>) -> String {
    image.target().map_or(String::new(), |code| {
        format!(
            "; meant for the {} (other firmware refuses it)",
            McuTarget::by_code(code).map_or("unknown target", McuTarget::name)
        )
    })
}

/// The model inputs of the calibration data (none without files).
fn calibration_inputs(paths: &[PathBuf]) -> Result<Vec<Vec<f32>>> {
    if paths.is_empty() {
        return Ok(Vec::new());
    }
    let data = pacoh_learn::data::read_paths(paths).context("--calibrate")?;
    let dim = data.input_names.len().max(1);
    Ok(data
        .tasks
        .iter()
        .flat_map(|t| t.x.chunks(dim).map(<[f32]>::to_vec))
        .collect())
}

/// `bytes`, or its integer copy (format version 4) calibrated on `integer` when given.
fn maybe_integer(bytes: Vec<u8>, integer: Option<&[Vec<f32>]>) -> Result<Vec<u8>> {
    match integer {
        None => Ok(bytes),
        Some(inputs) => {
            let int = pacoh_learn::formats::integer::integer_image(
                &bytes,
                inputs,
                pacoh_learn::formats::integer::DEFAULT_MARGIN,
            )
            .context("--integer")?;
            let slot = firmware_sim::vmcu::SLOT_LEN - pacoh_core::device::flash::TRAILER_LEN;
            if int.len() > slot {
                bail!(
                    "--integer: the image with its integer copy is {} bytes, more than a car's {slot}-byte model slot (without it {} bytes); the integer copy fits the car-2x32 preset",
                    int.len(),
                    bytes.len()
                );
            }
            Ok(int)
        }
    }
}

/// The image bytes of the posterior in `model` (with the actor of the policy in `policy`).
fn posterior_bytes(model: &Path, policy: Option<&Path>) -> Result<Vec<u8>> {
    let post = model_file::load_posterior(model)?;
    Ok(match &policy {
        None => export::posterior_image(&post)?,
        Some(path) => {
            let pol = model_file::load_policy(path)?;
            let ds = post.shape.output_dim;
            let da = post.shape.input_dim.saturating_sub(ds);
            if post.target != pacoh_core::Target::Delta
                || pol.state_dim != ds
                || pol.action_dim != da
            {
                bail!(
                    "{} is a policy for {} observations → {} actions; the model {} has {ds} → {da}",
                    path.display(),
                    pol.state_dim,
                    pol.action_dim,
                    model.display()
                );
            }
            // The car standardises the actor's input with the image's (the model's) normalisation.
            let pol = pol.renormalized(&post.norm.input_mean[..ds], &post.norm.input_std[..ds])?;
            let (shape, params) = pol.deploy_network();
            export::image_with_actor(
                &post,
                Some(export::ActorExport {
                    shape: &shape,
                    params: &params,
                    low: &pol.low,
                    high: &pol.high,
                }),
            )?
        }
    })
}

/// The image of the posterior or GrBAL network in `model` (with the actor of the policy in `policy`).
fn from_posterior(
    model: &Path,
    policy: Option<&Path>,
    finish: &dyn Fn(Vec<u8>) -> Result<Vec<u8>>,
    out: &Path,
) -> Result<()> {
    let head = pacoh_core::files::read_file(model)?;
    let bytes = if head.starts_with(&model_file::GRBAL_MAGIC) {
        if policy.is_some() {
            bail!(
                "{} is a GrBAL network: the car plans on it, it runs no SAC actor (leave --policy out)",
                model.display()
            );
        }
        export::grbal_image(
            &model_file::decode_grbal(&head).with_context(|| model.display().to_string())?,
        )?
    } else {
        posterior_bytes(model, policy)?
    };
    let bytes = finish(bytes)?;
    let image = ModelImage::parse(&bytes)?;
    write_atomically(out, &bytes)?;
    println!(
        "wrote {} ({} bytes, format version {}): {}, firmware preset: {}{}",
        out.display(),
        bytes.len(),
        image.version(),
        image.arch(),
        Preset::of(image.arch()).map_or("none", |p| p.name),
        image.actor().map_or(String::new(), |a| format!(
            "; SAC actor {}{}",
            a.arch,
            if pacoh_core::device::presets::is_car_actor(&image) {
                " (the car runs it instead of planning)"
            } else {
                ""
            }
        )) + &image.grbal().map_or(String::new(), |g| format!(
            "; GrBAL: the car adapts it on its last {} transitions with step {} before every step",
            g.window, g.inner_lr
        )) + if image.quant().is_some() {
            "; with its 16-bit integer copy (the car plans on it)"
        } else {
            ""
        } + &target_note(&image)
    );
    Ok(())
}

/// An untrained image of one of the firmware's architectures.
fn random_image(a: &BuildImageArgs, finish: &dyn Fn(Vec<u8>) -> Result<Vec<u8>>) -> Result<()> {
    let BuildImageArgs {
        seed,
        arch,
        activation,
        aleatoric_std,
        out,
        ..
    } = a;
    let (seed, activation, aleatoric_std) = (*seed, *activation, *aleatoric_std);
    let preset = Preset::by_name(arch).with_context(|| {
        format!(
            "unknown --arch {arch:?}; the firmware supports {}",
            PRESETS.map(|p| p.name).join(", ")
        )
    })?;
    if let Some(s) = aleatoric_std.filter(|s| !(s.is_finite() && *s > 0.0)) {
        bail!("--aleatoric-std must be a finite number > 0, got {s}");
    }
    let arch = preset.arch(activation.into());
    let bytes = finish(images::random_image(&arch, seed, aleatoric_std)?)?;
    write_atomically(out, &bytes)?;
    let image = ModelImage::parse(&bytes)?;
    println!(
        "wrote {} ({} bytes, format version {}): {arch}, seed {seed}{}",
        out.display(),
        bytes.len(),
        image.version(),
        target_note(&image)
    );
    Ok(())
}

/// Runs `pacoh inspect`.
pub fn inspect(a: &InspectArgs) -> Result<()> {
    let (file, json) = (&a.file, a.json);
    let bytes = read_file(file)?;
    if bytes.starts_with(&model_file::PRIORS_MAGIC)
        || bytes.starts_with(&model_file::POSTERIOR_MAGIC)
        || bytes.starts_with(&model_file::POLICY_MAGIC)
        || bytes.starts_with(&model_file::GRBAL_MAGIC)
    {
        let v = model_file::summary(&bytes).with_context(|| file.display().to_string())?;
        if json {
            println!("{}", serde_json::to_string_pretty(&v)?);
        } else {
            println!("{}: {}", file.display(), model_file::summary_text(&v));
        }
        return Ok(());
    }
    if bytes.starts_with(&pacoh_core::link::logfile::LOG_MAGIC) {
        let log = pacoh_core::link::logfile::read_log(&mut &bytes[..])
            .with_context(|| format!("{} is a damaged transition log", file.display()))?;
        let h = &log.header;
        let v = json!({
            "kind": "transition log",
            "plant": h.plant.as_str(),
            "task": h.task.as_str(),
            "obs_dim": h.obs_dim,
            "action_dim": h.action_dim,
            "dt": h.dt,
            "records": log.records.len(),
            "missing": log.missing,
        });
        if json {
            println!("{}", serde_json::to_string_pretty(&v)?);
        } else {
            println!(
                "{}: transition log of plant {}, task {}, {} records ({} missing), {} observations + {} actions at {} s",
                file.display(),
                h.plant,
                h.task,
                log.records.len(),
                log.missing,
                h.obs_dim,
                h.action_dim,
                h.dt
            );
        }
        return Ok(());
    }
    let image = parse_image(file, &bytes)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&inspect_json(&image))?);
    } else {
        print!("{}", inspect_text(file, &image));
    }
    Ok(())
}

/// The model image in `bytes`, or an error that names what the file is instead.
fn parse_image<'a>(file: &Path, bytes: &'a [u8]) -> Result<ModelImage<'a>> {
    match model_file::file_kind(bytes) {
        Some(kind) if kind != "model image" => bail!(
            "{} is a {kind}, not a model image{}",
            file.display(),
            if kind.starts_with("posterior") {
                format!(" (pacoh build-image --model {} makes one)", file.display())
            } else {
                String::new()
            }
        ),
        _ => ModelImage::parse(bytes)
            .with_context(|| format!("{} is not a valid image", file.display())),
    }
}

/// Runs `pacoh predict`.
pub fn predict(a: &PredictArgs) -> Result<()> {
    let (file, input, json) = (&a.file, &a.input, a.json);
    let bytes = read_file(file)?;
    let image = parse_image(file, &bytes)?;
    let x = parse_input(input)?;
    let p = images::predict(&image, &x)?;
    if json {
        let v = json!({
            "input": x,
            "mean": p.mean,
            "epistemic_std": p.epistemic_std,
            "aleatoric_std": p.aleatoric_std,
            "integer": p.integer.as_ref().map(|(m, s)| json!({"mean": m, "epistemic_std": s})),
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!("output      mean   epistemic_std   aleatoric_std");
        for o in 0..p.mean.len() {
            let ale = p
                .aleatoric_std
                .as_ref()
                .map_or("-".to_string(), |a| format!("{:.6}", a[o]));
            println!(
                "{o:>6} {:>9.6} {:>15.6} {:>15}",
                p.mean[o], p.epistemic_std[o], ale
            );
        }
        if let Some((mean, std)) = &p.integer {
            println!("the 16-bit integer copy (what the car plans on):");
            for (o, (m, s)) in mean.iter().zip(std).enumerate() {
                println!("{o:>6} {m:>9.6} {s:>15.6}");
            }
        }
    }
    Ok(())
}

/// Parses `v1,v2,…` into finite numbers.
fn parse_input(s: &str) -> Result<Vec<f32>> {
    s.split(',')
        .map(|t| {
            let v: f32 = t
                .trim()
                .parse()
                .with_context(|| format!("--input: {:?} is not a number", shorten(t)))?;
            if !v.is_finite() {
                bail!("--input: {:?} is not finite", shorten(t));
            }
            Ok(v)
        })
        .collect()
}

fn section_name(kind: u16) -> &'static str {
    match kind {
        SECTION_ENSEMBLE => "ensemble-weights",
        SECTION_ALEATORIC => "aleatoric-std",
        pacoh_core::image::format::SECTION_ACTOR => "sac-actor",
        SECTION_GRBAL => "grbal",
        pacoh_core::image::format::SECTION_QUANT => "integer-ensemble (16-bit)",
        pacoh_core::image::format::SECTION_TARGET => "target",
        _ => "unknown",
    }
}

/// The firmware preset that runs `image`: its ensemble's, or for a GrBAL image (one network) the preset
/// whose particles have that network's shape (a firmware reads one of them).
fn image_preset(image: &ModelImage<'_>) -> Option<Preset> {
    let a = image.arch();
    match image.grbal() {
        Some(_) => Preset::of(&pacoh_core::Arch {
            particles: pacoh_core::device::presets::CAR_PARTICLES as u16,
            ..*a
        }),
        None => Preset::of(a),
    }
}

/// One line on a GrBAL image's run-time adaptation and its network.
fn grbal_text(image: &ModelImage<'_>, g: &GrbalSpec) -> String {
    let a = image.arch();
    format!(
        "GrBAL          one network adapted on the last M = {} transitions with step α = {} before every \
         control step, then planned on greedily\n  network {}→{}×{}→{} {} ({}), {} parameters, {} MACs per forward\n",
        g.window,
        g.inner_lr,
        a.input_dim,
        a.depth,
        a.width,
        a.output_dim,
        a.activation.name(),
        a.target.name(),
        a.params_per_particle(),
        a.macs_per_particle()
    )
}

fn inspect_json(image: &ModelImage<'_>) -> serde_json::Value {
    let a = image.arch();
    let h = image.header();
    let mut offset = image.payload_offset();
    let sections: Vec<_> = h
        .sections
        .iter()
        .map(|s| {
            let v = json!({"kind": s.kind, "name": section_name(s.kind), "offset": offset, "bytes": s.len});
            offset += s.len as usize;
            v
        })
        .collect();
    json!({
        "valid": true,
        "format": "PCOH",
        "version": image.version(),
        "total_bytes": image.total_len(),
        "payload_offset": image.payload_offset(),
        "crc32c": format!("{:#010x}", image.crc()),
        "crc_ok": true,
        "arch": {
            "input_dim": a.input_dim,
            "output_dim": a.output_dim,
            "state_dim": a.state_dim(),
            "width": a.width,
            "depth": a.depth,
            "activation": a.activation.name(),
            "particles": a.particles,
            "target": a.target.name(),
            "firmware_preset": image_preset(image).map(|p| p.name),
        },
        "params_per_particle": a.params_per_particle(),
        "params_total": a.params_per_particle() * usize::from(a.particles),
        "macs_per_particle": a.macs_per_particle(),
        "macs_per_ensemble_forward": a.macs_per_particle() * usize::from(a.particles),
        "normalization": {
            "input_mean": h.norm.input_mean.as_slice(),
            "input_std": h.norm.input_std.as_slice(),
            "output_mean": h.norm.output_mean.as_slice(),
            "output_std": h.norm.output_std.as_slice(),
        },
        "sections": sections,
        "actor": image.actor().map(|act| {
            let x = act.arch;
            json!({
                "state_dim": x.state_dim,
                "action_dim": x.action_dim,
                "width": x.width,
                "depth": x.depth,
                "activation": x.activation.name(),
                "params": x.params(),
                "macs": x.params() - usize::from(x.width) * usize::from(x.depth) - usize::from(x.action_dim),
                "low": act.low.iter().collect::<Vec<_>>(),
                "high": act.high.iter().collect::<Vec<_>>(),
                "car_firmware_runs_it": pacoh_core::device::presets::is_car_actor(image),
            })
        }),
        "grbal": image.grbal().map(|g| {
            json!({
                "inner_lr": g.inner_lr,
                "window": g.window,
                "network": {
                    "input_dim": a.input_dim,
                    "width": a.width,
                    "depth": a.depth,
                    "output_dim": a.output_dim,
                    "activation": a.activation.name(),
                    "target": a.target.name(),
                    "params": a.params_per_particle(),
                    "macs": a.macs_per_particle(),
                },
            })
        }),
    })
}

fn inspect_text(file: &std::path::Path, image: &ModelImage<'_>) -> String {
    let a = image.arch();
    let h = image.header();
    let p = usize::from(a.particles);
    let mut s = format!(
        "{}: valid PACOH model image, format version {}, {} bytes\n",
        file.display(),
        image.version(),
        image.total_len()
    );
    s += &format!("architecture   {a}\n");
    s += &format!(
        "  inputs {} (state {} + action {}), outputs {}, {} hidden layers of {}, {}, {} particles, predicts {}\n",
        a.input_dim,
        a.state_dim(),
        usize::from(a.input_dim) - a.state_dim(),
        a.output_dim,
        a.depth,
        a.width,
        a.activation.name(),
        a.particles,
        a.target.name()
    );
    s += &format!(
        "  firmware preset: {}\n",
        image_preset(image).map_or("none (no firmware build runs it)", |p| p.name)
    );
    s += &format!(
        "parameters     {} per particle, {} in all\n",
        a.params_per_particle(),
        a.params_per_particle() * p
    );
    s += &format!(
        "MACs           {} per particle, {} per ensemble forward\n",
        a.macs_per_particle(),
        a.macs_per_particle() * p
    );
    s += &format!(
        "layout         header {} bytes, payload at offset {}\n",
        image.payload_offset(),
        image.payload_offset()
    );
    let mut offset = image.payload_offset();
    for sec in &h.sections {
        s += &format!(
            "  section {} ({}): {} bytes at offset {}\n",
            sec.kind,
            section_name(sec.kind),
            sec.len,
            offset
        );
        offset += sec.len as usize;
    }
    let fmt = |v: &[f32]| {
        v.iter()
            .map(|x| format!("{x:.4}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    s += &format!(
        "normalisation  input mean [{}], std [{}]\n               output mean [{}], std [{}]\n",
        fmt(&h.norm.input_mean),
        fmt(&h.norm.input_std),
        fmt(&h.norm.output_mean),
        fmt(&h.norm.output_std)
    );
    if let Some(act) = image.actor() {
        s += &format!(
            "SAC actor      {} ({} parameters), action bounds low [{}] high [{}]; {}\n",
            act.arch,
            act.arch.params(),
            fmt(&act.low.iter().collect::<Vec<_>>()),
            fmt(&act.high.iter().collect::<Vec<_>>()),
            if pacoh_core::device::presets::is_car_actor(image) {
                "the car firmware runs it instead of planning"
            } else {
                "no car firmware runs this actor"
            }
        );
    }
    if let Some(g) = image.grbal() {
        s += &grbal_text(image, &g);
    }
    s += &format!("CRC-32C        {:#010x} ok\n", image.crc());
    s
}
