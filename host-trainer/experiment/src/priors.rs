//! The tasks of an experiment seed and its meta-learned priors: the meta-training tasks' data collected
//! with the colored-noise exploration (as the car's data collection does), normalised, and PACOH-NN run on
//! it; the priors are saved in the experiment folder and loaded on a rerun.

use std::time::Instant;

use pacoh_core::files::sibling;

use anyhow::{Context, Result, bail};
use pacoh_learn::bayes::pacoh::Priors;
use pacoh_learn::data::Dataset;
use pacoh_learn::numerics::net::MlpShape;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::config::{ExperimentConfig, ExperimentSection};
use crate::seeds::Seeds;

/// The test tasks of `seed`.
pub fn test_tasks(e: &ExperimentSection, seed: u64) -> Vec<String> {
    if e.test_task_names.is_empty() {
        firmware_sim::collect::random_task_names(
            e.test_tasks,
            Seeds::new(seed).test_tasks(e.test_seed),
        )
    } else {
        e.test_task_names.clone()
    }
}

/// The meta-training tasks of `seed`.
pub fn train_tasks(e: &ExperimentSection, seed: u64) -> Vec<String> {
    if e.train_task_names.is_empty() {
        firmware_sim::collect::random_task_names(e.train_tasks, Seeds::new(seed).train_tasks())
    } else {
        e.train_task_names.clone()
    }
}

/// Refuses a seed whose test tasks include one of its meta-training tasks (random names can meet, e.g. a
/// `test_seed` of `1000 + seed`): test data never enters meta-training.
pub fn check_disjoint(e: &ExperimentSection, seed: u64) -> Result<()> {
    let train = train_tasks(e, seed);
    if let Some(t) = test_tasks(e, seed).iter().find(|t| train.contains(t)) {
        bail!(
            "seed {seed}: task {t} is both a meta-training and a test task: test data never enters meta-training"
        );
    }
    Ok(())
}

/// Collects the meta-training data of `seed` and meta-learns the priors (or loads them from `path`).
pub fn priors_for(
    cfg: &ExperimentConfig,
    seed: u64,
    shape: &MlpShape,
    path: &std::path::Path,
) -> Result<Priors> {
    let e = &cfg.experiment;
    let names = train_tasks(e, seed);
    let source = sibling(path, ".source");
    let fingerprint = fingerprint(cfg, seed, &names);
    if path.exists() {
        // Resume only priors proven to come from this configuration and seed.
        let stored = std::fs::read_to_string(&source).unwrap_or_default();
        let p = pacoh_learn::formats::model_file::load_priors(path)?;
        if stored.trim() != fingerprint || &p.shape != shape {
            bail!(
                "{} was not made by this configuration and seed ({} missing or different); remove it or use another --out",
                path.display(),
                source.display()
            );
        }
        return Ok(p);
    }
    let plan = firmware_sim::collect::CollectPlan {
        plant: e.env.clone(),
        tasks: names.clone(),
        episodes: e.meta_episodes,
        policy: pacoh_core::link::protocol::PolicyKind::Random {
            beta: 2.0,
            scale: e.exploration_scale,
        },
        seed: Seeds::new(seed).collection(),
        max_steps: None,
        transitions: e.meta_transitions,
    };
    let mut meta: Option<Dataset> = None;
    for t in 0..names.len() {
        let log = firmware_sim::collect::collect_task(&plan, t)?;
        let lf = pacoh_core::link::logfile::LogFile {
            header: log.header,
            records: log.records,
            missing: 0,
        };
        let d = pacoh_learn::data::log_dataset(&lf)?;
        match &mut meta {
            None => meta = Some(d),
            Some(m) => m.tasks.extend(d.tasks),
        }
    }
    let meta = meta.context("no meta-training task")?;
    let (norm, tasks) = pacoh_learn::data::normalize_all(&meta);
    let mut rng = ChaCha8Rng::seed_from_u64(Seeds::new(seed).meta_train());
    let t0 = Instant::now();
    let p = pacoh_learn::bayes::pacoh::meta_train(
        shape,
        &cfg.meta_train,
        &tasks,
        &mut rng,
        |_, _, _| {},
    );
    eprintln!(
        "seed {seed}: meta-trained {} priors on {} transitions of {} tasks in {:.1} s",
        p.len(),
        meta.n_points(),
        names.len(),
        t0.elapsed().as_secs_f64()
    );
    let priors = Priors {
        shape: shape.clone(),
        norm,
        target: pacoh_core::Target::Delta,
        priors: p,
    };
    // The fingerprint first: a kill between the two writes leaves no priors without their proof.
    pacoh_core::files::write_atomically(&source, format!("{fingerprint}\n").as_bytes())?;
    pacoh_learn::formats::model_file::save_priors(path, &priors)?;
    Ok(priors)
}

/// What the priors of `seed` are made from (the plant, the meta-training tasks and their data collection,
/// the networks, PACOH-NN's settings, the seed), as a CRC-64 of its TOML: stored beside the priors, compared
/// before they are reused.
fn fingerprint(cfg: &ExperimentConfig, seed: u64, tasks: &[String]) -> String {
    #[derive(Serialize)]
    struct Source<'a> {
        env: &'a str,
        seed: u64,
        tasks: &'a [String],
        meta_episodes: u32,
        meta_transitions: Option<u32>,
        exploration_scale: f32,
        model: &'a pacoh_learn::config::ModelConfig,
        meta_train: &'a pacoh_learn::bayes::pacoh::MetaConfig,
    }
    let e = &cfg.experiment;
    let text = toml::to_string(&Source {
        env: &e.env,
        seed,
        tasks,
        meta_episodes: e.meta_episodes,
        meta_transitions: e.meta_transitions,
        exploration_scale: e.exploration_scale,
        model: &cfg.model,
        meta_train: &cfg.meta_train,
    })
    .unwrap_or_default();
    let crc = crc::Crc::<u64>::new(&crc::CRC_64_ECMA_182);
    format!("config-crc64 = \"{:016x}\"", crc.checksum(text.as_bytes()))
}
