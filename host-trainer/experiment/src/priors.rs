//! The tasks of an experiment seed and its meta-learned models: the meta-training tasks' data collected
//! with the colored-noise exploration (as the car's data collection does), normalised, and PACOH-NN's
//! priors or GrBAL's network learned from it; each is saved in the experiment folder with the fingerprint
//! of what made it, and loaded on a rerun.

use std::path::{Path, PathBuf};
use std::time::Instant;

use pacoh_core::files::sibling;

use anyhow::{Context, Result, bail};
use pacoh_learn::bayes::pacoh::Priors;
use pacoh_learn::data::Dataset;
use pacoh_learn::grbal::GrbalModel;
use pacoh_learn::grbal::train::GrbalConfig;
use pacoh_learn::numerics::net::MlpShape;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::agents::MetaModel;
use crate::config::{ExperimentConfig, ExperimentSection};
use crate::mlgp::meta::MetaGp;
use crate::progress::Progress;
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

/// The meta-training data of one seed, collected on first use (a rerun whose meta-learned models are all
/// on disk collects nothing).
pub struct MetaData<'c> {
    cfg: &'c ExperimentConfig,
    seed: u64,
    data: Option<Dataset>,
}

impl<'c> MetaData<'c> {
    /// The data of `seed` under `cfg`, not collected yet.
    pub fn new(cfg: &'c ExperimentConfig, seed: u64) -> Self {
        Self {
            cfg,
            seed,
            data: None,
        }
    }

    /// The meta-training tasks' transitions, collected with the colored-noise exploration.
    fn get(&mut self) -> Result<&Dataset> {
        if self.data.is_none() {
            self.data = Some(collect(self.cfg, self.seed)?);
        }
        self.data.as_ref().context("no meta-training data")
    }
}

/// Collects the meta-training transitions of `seed`, one dataset task per meta-training task.
fn collect(cfg: &ExperimentConfig, seed: u64) -> Result<Dataset> {
    let e = &cfg.experiment;
    let names = train_tasks(e, seed);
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
    let probe = firmware_sim::plant::by_name(&e.env, None)?;
    // A plant wider than the car's controller (the MuJoCo plants) is explored in process, with the same
    // episodes and the same colored noise.
    let on_the_car = firmware_sim::vmcu::check_fits(probe.as_ref()).is_ok();
    for (t, name) in names.iter().enumerate() {
        let d = if on_the_car {
            let log = firmware_sim::collect::collect_task(&plan, t)?;
            let lf = pacoh_core::link::logfile::LogFile {
                header: log.header,
                records: log.records,
                missing: 0,
            };
            pacoh_learn::data::log_dataset(&lf)?
        } else {
            let rows = firmware_sim::collect::collect_task_in_process(&plan, t)?;
            pacoh_learn::data::transitions_dataset(
                name,
                probe.obs_dim(),
                probe.action_dim(),
                rows.iter()
                    .map(|r| (r.episode, &r.obs[..], &r.action[..], &r.next_obs[..])),
            )?
        };
        match &mut meta {
            None => meta = Some(d),
            Some(m) => m.tasks.extend(d.tasks),
        }
    }
    meta.context("no meta-training task")
}

/// The meta-learned models of one seed, each made (or loaded from the experiment folder) when the first
/// block that needs it runs: a resumed run whose remaining blocks need none of them touches none.
pub struct SeedModels<'c> {
    cfg: &'c ExperimentConfig,
    seed: u64,
    shape: MlpShape,
    paths: ModelPaths,
    data: MetaData<'c>,
    /// PACOH-NN's priors, once made.
    pub priors: Option<Priors>,
    /// GrBAL's network, once made.
    pub grbal: Option<GrbalModel>,
    /// ML-GP's GP, once made (in memory: it has no file).
    pub latent_gp: Option<MetaGp>,
    /// SGP-ML's GP, once made (in memory).
    pub pooled_gp: Option<MetaGp>,
}

/// The meta-learned models one agent is built with (what it needs of them is there, the rest `None`).
#[derive(Clone, Copy, Default)]
pub struct Meta<'m> {
    /// PACOH-NN's priors.
    pub priors: Option<&'m Priors>,
    /// GrBAL's network.
    pub grbal: Option<&'m GrbalModel>,
    /// The GP of a GP agent (ML-GP's or SGP-ML's).
    pub gp: Option<&'m MetaGp>,
}

/// Where the meta-learned models of one seed are kept.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ModelPaths {
    /// PACOH-NN's priors.
    pub priors: PathBuf,
    /// GrBAL's network.
    pub grbal: PathBuf,
}

impl ModelPaths {
    /// The files of `seed` in the experiment folder `out` (`priors-seed{seed}.pacoh`, `grbal-seed{seed}.pacoh`).
    pub fn in_folder(out: &Path, seed: u64) -> Self {
        Self {
            priors: out.join(format!("priors-seed{seed}.pacoh")),
            grbal: out.join(format!("grbal-seed{seed}.pacoh")),
        }
    }

    /// The file of the model `m` (`None` for [`MetaModel::Nothing`]).
    pub fn of(&self, m: MetaModel) -> Option<&Path> {
        match m {
            MetaModel::Nothing | MetaModel::LatentGp | MetaModel::PooledGp => None,
            MetaModel::PacohPriors => Some(&self.priors),
            MetaModel::Grbal => Some(&self.grbal),
        }
    }
}

impl<'c> SeedModels<'c> {
    /// The models of `seed` for networks of `shape`, kept in the experiment folder `out`.
    pub fn new(cfg: &'c ExperimentConfig, seed: u64, shape: &MlpShape, out: &Path) -> Self {
        Self::at(cfg, seed, shape, ModelPaths::in_folder(out, seed))
    }

    /// The models of `seed` for networks of `shape`, kept at `paths` (a sweep's shared model files).
    pub fn at(cfg: &'c ExperimentConfig, seed: u64, shape: &MlpShape, paths: ModelPaths) -> Self {
        Self {
            cfg,
            seed,
            shape: shape.clone(),
            paths,
            data: MetaData::new(cfg, seed),
            priors: None,
            grbal: None,
            latent_gp: None,
            pooled_gp: None,
        }
    }

    /// The models an agent that needs `m` is built with: the priors and GrBAL's network as they are
    /// (made or not), the GP that `m` names.
    pub fn for_agent(&self, m: MetaModel) -> Meta<'_> {
        Meta {
            priors: self.priors.as_ref(),
            grbal: self.grbal.as_ref(),
            gp: match m {
                MetaModel::LatentGp => self.latent_gp.as_ref(),
                MetaModel::PooledGp => self.pooled_gp.as_ref(),
                _ => None,
            },
        }
    }

    /// Makes (or loads) the model `m` unless it is there already.
    pub fn ensure(&mut self, m: MetaModel, progress: &Progress) -> Result<()> {
        let (cfg, seed, shape) = (self.cfg, self.seed, &self.shape);
        match m {
            MetaModel::Nothing => {}
            MetaModel::PacohPriors if self.priors.is_none() => {
                progress
                    .run
                    .set_message(format!("seed {seed}: meta-training"));
                let path = &self.paths.priors;
                self.priors = Some(priors_for(cfg, seed, shape, path, &mut self.data)?);
            }
            MetaModel::Grbal if self.grbal.is_none() => {
                progress
                    .run
                    .set_message(format!("seed {seed}: GrBAL meta-training"));
                let path = &self.paths.grbal;
                self.grbal = Some(grbal_for(cfg, seed, shape, path, &mut self.data, progress)?);
            }
            MetaModel::LatentGp if self.latent_gp.is_none() => {
                let latent = cfg.gp.fit.latent_dim;
                self.latent_gp = Some(gp_for(cfg, seed, latent, &mut self.data, progress)?);
            }
            MetaModel::PooledGp if self.pooled_gp.is_none() => {
                self.pooled_gp = Some(gp_for(cfg, seed, 0, &mut self.data, progress)?);
            }
            MetaModel::PacohPriors
            | MetaModel::Grbal
            | MetaModel::LatentGp
            | MetaModel::PooledGp => {}
        }
        Ok(())
    }
}

/// What a meta-learned model file is made by, and how it travels to and from disk.
struct Stored<T> {
    what: &'static str,
    save: fn(&Path, &T) -> Result<()>,
    load: fn(&Path) -> Result<T>,
    shape: fn(&T) -> &MlpShape,
}

/// The model at `path` when it was made by this configuration and seed (`fingerprint`, stored beside it),
/// otherwise `make`'s, saved there after its fingerprint.
fn resume_or_make<T>(
    path: &Path,
    fingerprint: &str,
    shape: &MlpShape,
    stored: Stored<T>,
    make: impl FnOnce() -> Result<T>,
) -> Result<T> {
    let source = sibling(path, ".source");
    if path.exists() {
        // Resume only models proven to come from this configuration and seed.
        let text = std::fs::read_to_string(&source).unwrap_or_default();
        let m = (stored.load)(path)?;
        if text.trim() != fingerprint || (stored.shape)(&m) != shape {
            bail!(
                "{} was not made by this configuration and seed ({} missing or different); remove it or use another --out",
                path.display(),
                source.display()
            );
        }
        return Ok(m);
    }
    let m = make()?;
    // The fingerprint first: a kill between the two writes leaves no model without its proof.
    pacoh_core::files::write_atomically(&source, format!("{fingerprint}\n").as_bytes())
        .with_context(|| format!("cannot write the {}' fingerprint", stored.what))?;
    (stored.save)(path, &m)?;
    Ok(m)
}

/// The priors of `seed`: loaded from `path`, or PACOH-NN run on the meta-training data and saved there.
pub fn priors_for(
    cfg: &ExperimentConfig,
    seed: u64,
    shape: &MlpShape,
    path: &Path,
    data: &mut MetaData<'_>,
) -> Result<Priors> {
    let names = train_tasks(&cfg.experiment, seed);
    let fp = fingerprint(cfg, seed, &names, Learner::Pacoh(&cfg.meta_train));
    let stored = Stored {
        what: "priors",
        save: pacoh_learn::formats::model_file::save_priors,
        load: pacoh_learn::formats::model_file::load_priors,
        shape: |p: &Priors| &p.shape,
    };
    resume_or_make(path, &fp, shape, stored, || {
        let meta = data.get()?;
        let (norm, tasks) = pacoh_learn::data::normalize_all(meta);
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
        Ok(Priors {
            shape: shape.clone(),
            norm,
            target: pacoh_core::Target::Delta,
            priors: p,
        })
    })
}

/// GrBAL's network of `seed`: loaded from `path`, or meta-trained with MAML on the same meta-training data
/// as the priors (the same normalisation) and saved there; `progress` shows the meta-steps.
pub fn grbal_for(
    cfg: &ExperimentConfig,
    seed: u64,
    shape: &MlpShape,
    path: &Path,
    data: &mut MetaData<'_>,
    progress: &Progress,
) -> Result<GrbalModel> {
    let names = train_tasks(&cfg.experiment, seed);
    let fp = fingerprint(cfg, seed, &names, Learner::Grbal(&cfg.grbal));
    let stored = Stored {
        what: "GrBAL network",
        save: pacoh_learn::formats::model_file::save_grbal,
        load: pacoh_learn::formats::model_file::load_grbal,
        shape: |m: &GrbalModel| &m.shape,
    };
    resume_or_make(path, &fp, shape, stored, || {
        let meta = data.get()?;
        let norm = pacoh_learn::data::fit_normalization(meta);
        let mut rng = ChaCha8Rng::seed_from_u64(Seeds::new(seed).grbal_meta_train());
        let g = &cfg.grbal;
        progress.start(
            format!(
                "seed {seed}: GrBAL meta-training ({} order)",
                if g.first_order { "first" } else { "second" }
            ),
            g.iterations,
        );
        let t0 = Instant::now();
        let mut last = 0.0;
        let segs = pacoh_learn::grbal::train::Segments::new(meta, &norm, g.segment_len())?;
        if !segs.left_out().is_empty() {
            progress.println(&format!(
                "seed {seed}: GrBAL leaves out the meta-training tasks without an episode of {} transitions: {}",
                g.segment_len(),
                segs.left_out().join(", ")
            ));
        }
        let m = pacoh_learn::grbal::train::meta_train(shape, g, &segs, &mut rng, |_, l| {
            last = l;
            progress.tick();
        })?;
        progress.println(&format!(
            "seed {seed}: GrBAL meta-trained {} steps on {} transitions of {} tasks in {:.1} s (last outer loss {last:.4})",
            g.iterations,
            meta.n_points(),
            names.len(),
            t0.elapsed().as_secs_f64()
        ));
        Ok(m)
    })
}

/// The GP of `seed` with `latent_dim` latent dimensions (ML-GP's, or 0: SGP-ML's), fitted on the
/// meta-training data; `progress` shows its Adam steps.
fn gp_for(
    cfg: &ExperimentConfig,
    seed: u64,
    latent_dim: usize,
    data: &mut MetaData<'_>,
    progress: &Progress,
) -> Result<MetaGp> {
    let meta = data.get()?;
    let what = if latent_dim > 0 { "ML-GP" } else { "SGP-ML" };
    let fit = &cfg.gp.fit;
    progress.start(format!("seed {seed}: {what} meta-training"), fit.steps);
    let t0 = Instant::now();
    let gp = MetaGp::fit(
        meta,
        latent_dim,
        fit,
        Seeds::new(seed).gp_meta_train(),
        |_, _| progress.tick(),
    )
    .with_context(|| format!("seed {seed}: {what}"))?;
    progress.println(&format!(
        "seed {seed}: {what} fitted {} Adam steps, {} inducing points, on {} transitions of {} tasks in {:.1} s",
        fit.steps,
        gp.model.outputs.first().map_or(0, |o| o.z.ncols()),
        meta.n_points(),
        meta.tasks.len(),
        t0.elapsed().as_secs_f64()
    ));
    Ok(gp)
}

/// The fingerprint of the model `m` of `seed` under `cfg` (`None` for [`MetaModel::Nothing`]): two
/// configurations whose fingerprints agree make the same model, so a sweep meta-trains it once.
pub fn model_fingerprint(cfg: &ExperimentConfig, seed: u64, m: MetaModel) -> Option<String> {
    let names = train_tasks(&cfg.experiment, seed);
    let learner = match m {
        // the GPs have no file to share: each job that needs one fits it
        MetaModel::Nothing | MetaModel::LatentGp | MetaModel::PooledGp => return None,
        MetaModel::PacohPriors => Learner::Pacoh(&cfg.meta_train),
        MetaModel::Grbal => Learner::Grbal(&cfg.grbal),
    };
    Some(fingerprint(cfg, seed, &names, learner))
}

/// The meta-learner whose settings a fingerprint covers.
enum Learner<'a> {
    Pacoh(&'a pacoh_learn::bayes::pacoh::MetaConfig),
    Grbal(&'a GrbalConfig),
}

/// What a meta-learned model of `seed` is made from (the plant, the meta-training tasks and their data
/// collection, the networks, the learner's meta-training settings, the seed), as a CRC-64 of its TOML: stored beside the
/// model, compared before it is reused.
fn fingerprint(
    cfg: &ExperimentConfig,
    seed: u64,
    tasks: &[String],
    learner: Learner<'_>,
) -> String {
    #[derive(Serialize)]
    struct Source<'a> {
        env: &'a str,
        seed: u64,
        tasks: &'a [String],
        meta_episodes: u32,
        meta_transitions: Option<u32>,
        exploration_scale: f32,
        model: &'a pacoh_learn::config::ModelConfig,
        meta_train: Option<&'a pacoh_learn::bayes::pacoh::MetaConfig>,
        grbal: Option<&'a GrbalConfig>,
    }
    let e = &cfg.experiment;
    // What happens after the meta-training (GrBAL's re-fits on a test task) does not make the model.
    let meta_only = |g: &GrbalConfig| GrbalConfig {
        refit_iterations: 0,
        ..g.clone()
    };
    let (meta_train, grbal) = match learner {
        Learner::Pacoh(m) => (Some(m), None),
        Learner::Grbal(g) => (None, Some(meta_only(g))),
    };
    let text = toml::to_string(&Source {
        env: &e.env,
        seed,
        tasks,
        meta_episodes: e.meta_episodes,
        meta_transitions: e.meta_transitions,
        exploration_scale: e.exploration_scale,
        model: &cfg.model,
        meta_train,
        grbal: grbal.as_ref(),
    })
    .unwrap_or_default();
    format!(
        "config-crc64 = \"{}\"",
        pacoh_learn::util::hash::crc64_hex(text.as_bytes())
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_grbal_fingerprint_covers_its_meta_training_not_its_refits() {
        let cfg = ExperimentConfig::default();
        let tasks = ["a".to_string(), "b".to_string()];
        let fp = |c: &ExperimentConfig| fingerprint(c, 0, &tasks, Learner::Grbal(&c.grbal));
        let mut refits = cfg.clone();
        refits.grbal.refit_iterations = 500;
        assert_eq!(fp(&refits), fp(&cfg));
        let mut other = cfg.clone();
        other.grbal.past = 16;
        assert_ne!(fp(&other), fp(&cfg));
        assert_ne!(
            fingerprint(&cfg, 1, &tasks, Learner::Grbal(&cfg.grbal)),
            fp(&cfg)
        );
        // PACOH-NN's priors and GrBAL's network of one seed are told apart
        assert_ne!(
            fingerprint(&cfg, 0, &tasks, Learner::Pacoh(&cfg.meta_train)),
            fp(&cfg)
        );
    }
}
