//! The `pacoh` subcommands. Every failure is reported as one line on stderr (`error: …`) with exit status 1;
//! usage errors as one line too (clap's first line), with exit status 2.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use pacoh_core::ModelImage;
use pacoh_core::image::{SECTION_ALEATORIC, SECTION_ENSEMBLE};
use pacoh_core::presets::{PRESETS, Preset};
use serde_json::json;

use crate::commands::{self, AdaptArgs, EvalArgs, GenData, MetaEvalArgs, MetaTrainArgs};
use crate::serial;
use pacoh_learn::formats::{export, images, model_file};
use pacoh_learn::numerics::net::ActivationName as ActivationArg;

/// PACOH-RL host tool: meta-learn BNN priors (PACOH-NN), adapt posteriors (SVGD) to a new task, evaluate
/// them, and build, inspect and run model images for the car's firmware.
#[derive(Debug, Parser)]
#[command(name = "pacoh", version, about, long_about = None)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Meta-learn K BNN priors (PACOH-NN) from the tasks of a dataset and save them.
    MetaTrain(MetaTrainArgs),
    /// Fit the K·L posterior particles (SVGD) to a target task from meta-learned priors, or, without
    /// --priors, the BNN with a fixed isotropic prior; save the posterior.
    Adapt(AdaptArgs),
    /// Score a posterior on test data: RMSE, NLL per point, calibration error.
    Eval(EvalArgs),
    /// Meta-test: adapt to each task's context points and score on its query points, averaged over tasks.
    MetaEval(MetaEvalArgs),
    /// Write a benchmark dataset.
    #[command(subcommand)]
    GenData(GenData),
    /// Train a SAC policy on a posterior's dynamics model (model rollouts from the target data's
    /// observations; `[sac]` of the configuration) and save it; `pacoh build-image --policy` puts its actor on
    /// the car.
    TrainPolicy(crate::commands::TrainPolicyArgs),
    /// Write a model image: from a trained posterior (`--model`, any architecture the format describes),
    /// or `--random`, an untrained ensemble with the car's dimensions (state 6 + action 2 → state change
    /// 6, 9 particles).
    BuildImage {
        /// A posterior file from `pacoh adapt`: its particles, normalisation and likelihood stds.
        #[arg(long, conflicts_with = "random", required_unless_present = "random")]
        model: Option<PathBuf>,
        /// With --model: a policy file from `pacoh train-policy`; its actor goes into the image (format
        /// version 2) and the car runs it instead of planning. It must fit the model (observations → actions).
        #[arg(long, requires = "model")]
        policy: Option<PathBuf>,
        /// Draw the weights at random (Glorot-uniform, independently per particle).
        #[arg(long)]
        random: bool,
        /// With --random: seed of the random weights (the same seed always gives the same image).
        #[arg(long, default_value_t = 0, conflicts_with = "model")]
        seed: u64,
        /// With --random: one of the firmware's architectures, car-2x32 or car-2x64 (two hidden layers of
        /// 32 or 64 units).
        #[arg(long, default_value = "car-2x32", conflicts_with = "model")]
        arch: String,
        /// With --random: hidden-layer activation.
        #[arg(long, value_enum, default_value = "relu", conflicts_with = "model")]
        activation: ActivationArg,
        /// With --random: also store a constant aleatoric std (normalised units, > 0) for every particle
        /// and output.
        #[arg(long, allow_negative_numbers = true, conflicts_with = "model")]
        aleatoric_std: Option<f32>,
        /// Output file (written atomically: nothing is left behind on failure).
        #[arg(long)]
        out: PathBuf,
    },
    /// Validate an image and print its header, architecture, sizes and CRC status (or summarise a priors or
    /// posterior file). Exit status 0 for a valid file; otherwise one line naming the problem and status 1.
    Inspect {
        /// The image, priors or posterior file.
        file: PathBuf,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// The closed loop on a simulated plant: meta-train on training tasks, then on each test task plan with
    /// iCEM on the posterior (or run a SAC policy trained on it) and re-fit it after every episode; against
    /// the baselines and the oracle. Writes OUT/episodes.csv, OUT/summary.csv, OUT/returns.svg and
    /// OUT/config.toml. With only --out: the built-in default (the car; PACOH-RL, H-UCRL and the oracle;
    /// 3 seeds × 2 test settings × 10 episodes; a few minutes on 2 cores).
    Experiment(pacoh_experiment::ExperimentArgs),
    /// Show the car's status over its serial port: episode, log, both model slots.
    Status(serial::StatusArgs),
    /// Flash a model image into the car's inactive slot over its serial port, then activate it (an
    /// interrupted flash leaves the previous image running).
    Flash(serial::FlashArgs),
    /// Start an episode on the car over its serial port (exploration policy) and wait for its end, or stop
    /// the running one.
    Episode(serial::EpisodeArgs),
    /// Pull the car's transition log over its serial port into a log file, then free it on the car.
    PullLogs(serial::PullLogsArgs),
    /// Run the image's ensemble on one input and print, per output, the predictive mean and the epistemic
    /// (and, if stored, aleatoric) std; any architecture (the car's with the firmware's own code). For the
    /// car: the predicted next state.
    Predict {
        /// The image file.
        file: PathBuf,
        /// Comma-separated input values: the state then the action (s1,…,s6,a1,a2 for the car).
        #[arg(long, allow_hyphen_values = true)]
        input: String,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
}

/// Parses the command line, runs it, and turns any error into one line on stderr.
pub fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => return usage_error(e),
    };
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// Help and version go out as clap writes them; a usage error becomes its first line (status 2).
pub fn usage_error(e: clap::Error) -> ExitCode {
    use clap::error::ErrorKind::{
        DisplayHelp, DisplayHelpOnMissingArgumentOrSubcommand, DisplayVersion,
    };
    if matches!(
        e.kind(),
        DisplayHelp | DisplayVersion | DisplayHelpOnMissingArgumentOrSubcommand
    ) {
        e.exit();
    }
    let msg = e.to_string();
    eprintln!(
        "{} (see --help)",
        msg.lines()
            .take_while(|l| !l.starts_with("Usage:"))
            .map(str::trim)
            .filter(|l| !l.is_empty())
            .collect::<Vec<_>>()
            .join(" ")
    );
    ExitCode::from(2)
}

/// Runs one parsed command.
pub fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::MetaTrain(a) => commands::meta_train(&a),
        Command::Adapt(a) => commands::adapt(&a),
        Command::Eval(a) => commands::eval(&a),
        Command::MetaEval(a) => commands::meta_eval(&a),
        Command::GenData(g) => commands::gen_data(&g),
        Command::TrainPolicy(a) => commands::train_policy(&a),
        Command::Experiment(a) => pacoh_experiment::run(&a),
        Command::Status(a) => serial::status(&a),
        Command::Flash(a) => serial::flash(&a),
        Command::PullLogs(a) => serial::pull_logs(&a),
        Command::Episode(a) => serial::episode(&a),
        Command::BuildImage {
            model: Some(model),
            policy,
            out,
            ..
        } => {
            let post = model_file::load_posterior(&model)?;
            let bytes = match &policy {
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
                    let pol =
                        pol.renormalized(&post.norm.input_mean[..ds], &post.norm.input_std[..ds])?;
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
            };
            let image = ModelImage::parse(&bytes)?;
            pacoh_learn::util::fs::write_atomically(&out, &bytes)?;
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
                    if pacoh_core::presets::is_car_actor(&image) {
                        " (the car runs it instead of planning)"
                    } else {
                        ""
                    }
                ))
            );
            Ok(())
        }
        Command::BuildImage {
            model: None,
            random,
            seed,
            arch,
            policy: _,
            activation,
            aleatoric_std,
            out,
        } => {
            debug_assert!(random, "clap requires --model or --random");
            let preset = Preset::by_name(&arch).with_context(|| {
                format!(
                    "unknown --arch {arch:?}; the firmware supports {}",
                    PRESETS.map(|p| p.name).join(", ")
                )
            })?;
            if let Some(s) = aleatoric_std.filter(|s| !(s.is_finite() && *s > 0.0)) {
                bail!("--aleatoric-std must be a finite number > 0, got {s}");
            }
            let arch = preset.arch(activation.into());
            let bytes = images::random_image(&arch, seed, aleatoric_std)?;
            pacoh_learn::util::fs::write_atomically(&out, &bytes)?;
            println!(
                "wrote {} ({} bytes): {arch}, seed {seed}",
                out.display(),
                bytes.len()
            );
            Ok(())
        }
        Command::Inspect { file, json } => {
            let bytes = pacoh_learn::util::fs::read_file(&file)?;
            if bytes.starts_with(&model_file::PRIORS_MAGIC)
                || bytes.starts_with(&model_file::POSTERIOR_MAGIC)
                || bytes.starts_with(&model_file::POLICY_MAGIC)
            {
                let v = model_file::summary(&bytes).with_context(|| file.display().to_string())?;
                if json {
                    println!("{}", serde_json::to_string_pretty(&v)?);
                } else {
                    println!("{}: {}", file.display(), model_file::summary_text(&v));
                }
                return Ok(());
            }
            let image = ModelImage::parse(&bytes)
                .with_context(|| format!("{} is not a valid image", file.display()))?;
            if json {
                println!("{}", serde_json::to_string_pretty(&inspect_json(&image))?);
            } else {
                print!("{}", inspect_text(&file, &image));
            }
            Ok(())
        }
        Command::Predict { file, input, json } => {
            let bytes = pacoh_learn::util::fs::read_file(&file)?;
            let image = ModelImage::parse(&bytes)
                .with_context(|| format!("{} is not a valid image", file.display()))?;
            let x = parse_input(&input)?;
            let p = images::predict(&image, &x)?;
            if json {
                let v = json!({
                    "input": x,
                    "mean": p.mean,
                    "epistemic_std": p.epistemic_std,
                    "aleatoric_std": p.aleatoric_std,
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
            }
            Ok(())
        }
    }
}

/// Parses `v1,v2,…` into finite numbers.
fn parse_input(s: &str) -> Result<Vec<f32>> {
    s.split(',')
        .map(|t| {
            let v: f32 = t
                .trim()
                .parse()
                .with_context(|| format!("--input: {t:?} is not a number"))?;
            if !v.is_finite() {
                bail!("--input: {t:?} is not finite");
            }
            Ok(v)
        })
        .collect()
}

fn section_name(kind: u16) -> &'static str {
    match kind {
        SECTION_ENSEMBLE => "ensemble-weights",
        SECTION_ALEATORIC => "aleatoric-std",
        pacoh_core::image::SECTION_ACTOR => "sac-actor",
        _ => "unknown",
    }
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
            "firmware_preset": Preset::of(a).map(|p| p.name),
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
                "car_firmware_runs_it": pacoh_core::presets::is_car_actor(image),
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
        Preset::of(a).map_or("none (no firmware build runs it)", |p| p.name)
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
            if pacoh_core::presets::is_car_actor(image) {
                "the car firmware runs it instead of planning"
            } else {
                "no car firmware runs this actor"
            }
        );
    }
    s += &format!("CRC-32C        {:#010x} ok\n", image.crc());
    s
}
