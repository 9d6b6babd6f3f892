//! The `pacoh` subcommands. Every failure is reported as one line on stderr (`error: …`) with exit status 1;
//! usage errors as one line too (clap's first line), with exit status 2.

use std::process::ExitCode;

use anyhow::Result;
use clap::{Parser, Subcommand};

use crate::commands::{
    self,
    data::GenData,
    learn::{AdaptArgs, EvalArgs, MetaEvalArgs, MetaTrainArgs},
};
use crate::serial;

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
    TrainPolicy(commands::policy::TrainPolicyArgs),
    /// Meta-learn GrBAL's network with MAML (one gradient step on the last M transitions adapts it to the
    /// dynamics at hand) from the tasks of a transition dataset and save it; `pacoh build-image --model` turns
    /// it into the image the car adapts on before every control step.
    GrbalTrain(commands::grbal::GrbalTrainArgs),
    /// Write a model image: from a trained posterior (`--model`, any architecture the format describes),
    /// or `--random`, an untrained ensemble with the car's dimensions (state 6 + action 2 → state change
    /// 6, 9 particles).
    BuildImage(commands::image::BuildImageArgs),
    /// Validate an image and print its header, architecture, sizes and CRC status (or summarise a priors or
    /// posterior file). Exit status 0 for a valid file; otherwise one line naming the problem and status 1.
    Inspect(commands::image::InspectArgs),
    /// The closed loop on a simulated plant: meta-train on training tasks, then on each test task plan with
    /// iCEM on the posterior (or run a SAC policy trained on it) and re-fit it after every episode; against
    /// the baselines and the oracle. Writes OUT/episodes.csv, OUT/summary.csv, OUT/returns.svg and
    /// OUT/config.toml. With only --out: the built-in default (the car; PACOH-RL, H-UCRL and the oracle;
    /// 3 seeds × 2 test settings × 10 episodes; a few minutes on 2 cores).
    Experiment(pacoh_experiment::ExperimentArgs),
    /// Grids of experiments (seeds × tasks × agents × environments × any configuration key) as manifests of
    /// independent jobs: `plan` them, run them as Slurm job arrays (`slurm --submit`) or here (`local -j N`),
    /// follow them (`status`), and `merge` them into the files `pacoh experiment` writes.
    Sweep(pacoh_experiment::sweep::SweepArgs),
    /// ML-GP's benchmark ("Meta Reinforcement Learning with Latent Variable Gaussian Processes",
    /// Sæmundsson, Hofmann, Deisenroth, UAI 2018): its protocol (meta-training passes over the training
    /// tasks, then the test tasks with a single shot first) for ML-GP, SGP-ML and SGP-I over random
    /// initialisations, one job per model and initialisation (OUT/jobs/; a job stopped midway goes on
    /// from its last model update, OUT/jobs/*.checkpoint); then its Tables 1–2
    /// (OUT/table.csv, table.md: train and test interaction time, single-shot success, ± standard error;
    /// table.md also the trials by which 80 % / 90 % of the test tasks are solved, and the paper's
    /// table beneath) and Figs. 6–7 (OUT/curve.csv, success.svg). Paper scale (180 inducing points, 5 000 Adam steps per
    /// update, 15 trials, 20 initialisations) takes hours per initialisation on 2 cores; the planner uses
    /// RAYON_NUM_THREADS threads.
    GpBenchmark(pacoh_experiment::mlgp::benchmark::GpBenchmarkArgs),
    /// ML-GP's model-quality experiment (the same paper's §4.1, Fig. 3): ML-GP and the sparse GP without
    /// a latent variable fitted on six cart-poles under one fixed control sequence, then one-step RMSE
    /// and NLL on 14 held-out cart-poles (ML-GP inferring the new task's latent from the first steps and
    /// online after each), against the number of inducing points. Writes OUT/summary.csv, OUT/rmse.svg,
    /// OUT/nll.svg and one resumable file per model and size under OUT/runs/.
    GpPrediction(pacoh_experiment::mlgp::prediction::GpPredictionArgs),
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
    Predict(commands::image::PredictArgs),
}

/// Parses the command line, runs it, and turns any error into one line on stderr (a closed standard output
/// ends the program quietly, with the status of a broken pipe).
pub fn main() -> ExitCode {
    pacoh_core::files::exit_quietly_on_broken_pipe();
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => return usage_error(e),
    };
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => ExitCode::from(pacoh_core::files::report_failure(&*e, &format!("{e:#}"))),
    }
}

/// Help and version go out as clap writes them (so does the help of `pacoh` without arguments); a usage
/// error becomes its first line (status 2).
pub fn usage_error(e: clap::Error) -> ExitCode {
    // Help and version, and the help of a bare `pacoh` (no arguments at all), as clap writes them.
    if !e.use_stderr() || std::env::args_os().len() <= 1 {
        e.exit();
    }
    eprintln!("{}", pacoh_core::files::usage_line(&e.to_string()));
    ExitCode::from(2)
}

/// Runs one parsed command.
pub fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::MetaTrain(a) => commands::learn::meta_train(&a),
        Command::Adapt(a) => commands::learn::adapt(&a),
        Command::Eval(a) => commands::learn::eval(&a),
        Command::MetaEval(a) => commands::learn::meta_eval(&a),
        Command::GenData(g) => commands::data::gen_data(&g),
        Command::TrainPolicy(a) => commands::policy::train_policy(&a),
        Command::GrbalTrain(a) => commands::grbal::grbal_train(&a),
        Command::Experiment(a) => pacoh_experiment::run(&a),
        Command::Sweep(a) => pacoh_experiment::sweep::run(&a),
        Command::GpBenchmark(a) => pacoh_experiment::mlgp::benchmark::run(&a),
        Command::GpPrediction(a) => pacoh_experiment::mlgp::prediction::run(&a),
        Command::Status(a) => serial::status(&a),
        Command::Flash(a) => serial::flash(&a),
        Command::PullLogs(a) => serial::pull_logs(&a),
        Command::Episode(a) => serial::episode(&a),
        Command::BuildImage(a) => commands::image::build_image(&a),
        Command::Inspect(a) => commands::image::inspect(&a),
        Command::Predict(a) => commands::image::predict(&a),
    }
}
