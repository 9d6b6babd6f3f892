//! The MuJoCo plants (cargo feature `mujoco`): Gymnasium's models stepped by MuJoCo 3.17 through `mujoco-rs`,
//! behind the same [`Plant`] interface as the native plants.
//!
//! - [`half_cheetah`]: `half-cheetah` (the PACOH-RL paper's randomised half-cheetah, 250 steps) and
//!   `cheetah-dir` (Half-Cheetah-Direction of the meta-RL robustness study, direction ±1, 200 steps);
//! - [`pusher`]: `pusher` (Gymnasium's dense Pusher-v5 reward) and `sparse-pusher` (the PACOH-RL reference's
//!   sparse reach-then-fetch reward), 150 steps;
//! - [`ant`]: `ant-dir` (Ant-Direction, goal angle on the circle, 200 steps, early termination), with its
//!   task sets ([`ant::TaskSet`]).
//!
//! # Setup
//!
//! `bash scripts/setup.sh` unpacks the MuJoCo library and Gymnasium's MJCF files into `.mujoco/`; the build
//! links the library from there (`.cargo/config.toml`: `MUJOCO_DYNAMIC_LINK_DIR`, and an rpath relative to
//! the binaries), and the plants read the models from [`assets_dir`]. A missing model file is one error line
//! that says what to run.
//!
//! # Semantics shared by every MuJoCo plant
//!
//! - One control step is `frame_skip` = 5 MuJoCo steps (Gymnasium's), with the normalised action `a ∈ [−1, 1]`
//!   mapped onto each actuator's control range (`ctrl = lo + (a + 1)/2·(hi − lo)`; the pusher's is ±2).
//! - Observations follow Gymnasium's v5 environments, body positions included: Gymnasium reads
//!   `data.xpos` after `mj_step`, which holds the kinematics of the last sub-step's *start*; the plants read
//!   the same values, so the observation is not a function of `qpos` alone and the plant's state carries
//!   what it observes beyond `qpos` and `qvel` (each plant's [`Plant::state_names`]).
//! - Random tasks (`random-<seed>`), the reference's randomisation (`RandomMujocoEnv` of the PACOH-RL
//!   reference): every body mass, every component of every body inertia and of every geom friction
//!   multiplied by `1.5^U(−3, 3)`, every dof damping by `1.3^U(−3, 3)`, drawn in that order from stream 2 of
//!   the task seed, applied to the *nominal* values (the reference multiplies arrays that alias the model's,
//!   so its later draws compound; not copied). Derived constants are not recomputed (`mj_setConst` is not
//!   called), as in the reference.
//! - No observation noise. A diverging simulation (MuJoCo's bad-acceleration warning, or a non-finite
//!   state) ends the episode: the plant keeps its last finite state, the step pays 0, and
//!   [`Plant::fault`] says what happened, so runners drop that step and keep the transitions before it.

use std::path::PathBuf;
use std::sync::{Arc, LazyLock, Mutex};

use anyhow::{Context, Result, bail};
use mujoco_rs::prelude::*;
use mujoco_rs::wrappers::mj_data::MjtWarning;
use mujoco_rs::wrappers::mj_model::MjtObjBase;
use pacoh_core::control::reward::Task;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::{Plant, RESET_STREAM, Step, TASK_STREAM, action_component, log_uniform_factor, rng};

pub mod ant;
pub mod half_cheetah;
pub mod pusher;

/// MuJoCo steps per control step (Gymnasium's `frame_skip`).
pub const FRAME_SKIP: usize = 5;
/// Scale of the locomotion plants' reset noise (Gymnasium's `reset_noise_scale`).
pub const RESET_NOISE: f64 = 0.1;
/// Base of the mass, inertia and friction multipliers of a random task.
pub const BODY_FACTOR_BASE: f64 = 1.5;
/// Base of the damping multipliers of a random task.
pub const DAMPING_FACTOR_BASE: f64 = 1.3;
/// The exponents' range `U(−limit, limit)` of a random task (the reference's `random_scale_limit`).
pub const FACTOR_LIMIT: f64 = 3.0;

/// Where the plants read Gymnasium's MJCF files: `$PACOH_MUJOCO_ASSETS` at run time, else the build's
/// (`.mujoco/assets` of the checkout, set by `.cargo/config.toml`).
pub fn assets_dir() -> PathBuf {
    std::env::var_os("PACOH_MUJOCO_ASSETS")
        .map(PathBuf::from)
        .or_else(|| option_env!("PACOH_MUJOCO_ASSETS").map(PathBuf::from))
        .unwrap_or_else(|| PathBuf::from(".mujoco/assets"))
}

/// The model in `file` of [`assets_dir`], as loaded (nominal parameters).
fn load_nominal(file: &str) -> Result<MjModel> {
    let path = assets_dir().join(file);
    if !path.is_file() {
        bail!(
            "MuJoCo model file {} not found: run `bash scripts/setup.sh` (or point PACOH_MUJOCO_ASSETS at \
             Gymnasium's assets folder)",
            path.display()
        );
    }
    MjModel::from_xml(&path).with_context(|| format!("loading the MuJoCo model {}", path.display()))
}

/// Every nominal model, parsed once per process (a random task copies one and changes the copy).
static NOMINAL: LazyLock<Mutex<Vec<(&'static str, Arc<MjModel>)>>> =
    LazyLock::new(Default::default);

/// MuJoCo's warnings and errors, on standard error (once each per process) instead of its default console
/// (standard output, where a rollout writes its CSV) and `MUJOCO_LOG.TXT` in the working directory; its
/// information messages are dropped.
fn log_to_stderr(message: &mujoco_rs::wrappers::mj_logging::MjLogMessage) {
    use mujoco_rs::wrappers::mj_logging::MjtLogLevel;
    static SEEN: Mutex<Vec<String>> = Mutex::new(Vec::new());
    if (message.level() as i32) < MjtLogLevel::mjLOG_WARNING as i32 {
        return;
    }
    let text = message.subject().to_string();
    let mut seen = SEEN.lock().unwrap_or_else(|e| e.into_inner());
    if !seen.contains(&text) {
        eprintln!("MuJoCo: {text}");
        seen.push(text);
    }
}

/// The nominal model of `file`, parsed on first use.
fn nominal(file: &'static str) -> Result<Arc<MjModel>> {
    let mut cache = NOMINAL.lock().unwrap_or_else(|e| e.into_inner());
    static HOOK: std::sync::Once = std::sync::Once::new();
    // SAFETY: every use of MuJoCo in this crate goes through a model this function returns, so before its
    // first return no other thread runs MuJoCo; the cache's lock is held.
    #[allow(unsafe_code)]
    HOOK.call_once(|| unsafe { mujoco_rs::logging::set_log_handler(log_to_stderr) });
    if let Some((_, m)) = cache.iter().find(|(f, _)| *f == file) {
        return Ok(m.clone());
    }
    let m = Arc::new(load_nominal(file)?);
    cache.push((file, m.clone()));
    Ok(m)
}

/// Multiplies `values` element by element by `base^U(−limit, limit)` drawn from `r`.
fn scale_each(values: &mut [f64], r: &mut ChaCha8Rng, base: f64) {
    for v in values {
        *v *= log_uniform_factor(r, base, FACTOR_LIMIT);
    }
}

/// The reference's random task of seed `seed` applied to `model` (module docs).
pub(crate) fn randomise(model: &mut MjModel, seed: u64) {
    let mut r = rng(seed, TASK_STREAM);
    scale_each(model.body_mass_mut(), &mut r, BODY_FACTOR_BASE);
    scale_each(
        model.body_inertia_mut().as_flattened_mut(),
        &mut r,
        BODY_FACTOR_BASE,
    );
    scale_each(
        model.geom_friction_mut().as_flattened_mut(),
        &mut r,
        BODY_FACTOR_BASE,
    );
    scale_each(model.dof_damping_mut(), &mut r, DAMPING_FACTOR_BASE);
}

/// The model of `file` for the physics `random` (`None`: nominal; `Some(seed)`: the random task).
fn model_for(file: &'static str, random: Option<u64>) -> Result<Arc<MjModel>> {
    let nominal = nominal(file)?;
    Ok(match random {
        None => nominal,
        Some(seed) => {
            let mut m = (*nominal).clone();
            randomise(&mut m, seed);
            Arc::new(m)
        }
    })
}

/// A MuJoCo simulation: the model (shared by clones; never changed once built) and the data.
#[derive(Clone, Debug)]
pub(crate) struct Sim {
    data: MjData<Arc<MjModel>>,
    /// Whether each step also computes the bodies' contact wrenches (`mj_rnePostConstraint`).
    forces: bool,
}

impl Sim {
    /// A simulation of `model` at its reference configuration.
    fn new(model: Arc<MjModel>, forces: bool) -> Self {
        let mut data = MjData::new(model);
        data.forward();
        Self { data, forces }
    }

    /// The model.
    pub(crate) fn model(&self) -> &MjModel {
        self.data.model()
    }

    /// Simulation time step (s) of one MuJoCo step.
    pub(crate) fn timestep(&self) -> f64 {
        self.model().opt().timestep
    }

    /// `qpos`.
    pub(crate) fn qpos(&self) -> &[f64] {
        self.data.qpos()
    }

    /// `qvel`.
    pub(crate) fn qvel(&self) -> &[f64] {
        self.data.qvel()
    }

    /// The reference configuration `qpos0`.
    pub(crate) fn qpos0(&self) -> Vec<f64> {
        self.model().qpos0().to_vec()
    }

    /// The frame position (`xpos`) of body `id`, as MuJoCo last computed it.
    pub(crate) fn xpos(&self, id: usize) -> [f64; 3] {
        self.data.xpos()[id]
    }

    /// The id of body `name`; errors name the model's missing body.
    pub(crate) fn body(&self, name: &str) -> Result<usize> {
        self.model()
            .name_to_id(MjtObjBase::mjOBJ_BODY, name)
            .with_context(|| format!("the MuJoCo model has no body '{name}'"))
    }

    /// The contact wrenches of every body but the world, each component clipped to [−1, 1].
    pub(crate) fn clipped_contact_forces(&self) -> Vec<f64> {
        self.data.cfrc_ext()[1..]
            .iter()
            .flatten()
            .map(|f| f.clamp(-1.0, 1.0))
            .collect()
    }

    /// A fresh episode at `qpos`, `qvel` (as Gymnasium's `mj_resetData` then `set_state`: warm start and
    /// time reset, kinematics recomputed).
    pub(crate) fn set(&mut self, qpos: &[f64], qvel: &[f64]) {
        self.data.reset();
        self.data.qpos_mut().copy_from_slice(qpos);
        self.data.qvel_mut().copy_from_slice(qvel);
        self.data.forward();
    }

    /// One control step of normalised action `action`; `Err` with MuJoCo's reason when the simulation
    /// diverged (the data are then MuJoCo's reset, not to be observed).
    fn step(&mut self, action: &[f64]) -> Result<(), String> {
        let ranges: Vec<[f64; 2]> = self.model().actuator_ctrlrange().to_vec();
        for (i, (c, [lo, hi])) in self.data.ctrl_mut().iter_mut().zip(ranges).enumerate() {
            *c = lo + (action_component(action, i) + 1.0) * 0.5 * (hi - lo);
        }
        let bad = [
            (MjtWarning::mjWARN_BADQPOS, "position"),
            (MjtWarning::mjWARN_BADQVEL, "velocity"),
            (MjtWarning::mjWARN_BADQACC, "acceleration"),
        ];
        let count = |d: &MjData<Arc<MjModel>>| bad.map(|(w, _)| d.warning()[w as usize].number);
        let before = count(&self.data);
        for _ in 0..FRAME_SKIP {
            self.data.step();
        }
        if self.forces {
            self.data.rne_post_constraint();
        }
        let after = count(&self.data);
        if let Some(k) = (0..bad.len()).find(|&k| after[k] != before[k]) {
            let (w, what) = bad[k];
            return Err(format!(
                "MuJoCo reported an unstable {what} at dof {}",
                self.data.warning()[w as usize].lastinfo
            ));
        }
        if let Some(i) = self.qpos().iter().chain(self.qvel()).position(|v| !v.is_finite()) {
            return Err(format!("state component {i} is not finite"));
        }
        Ok(())
    }
}

/// Which MuJoCo plant: its morphology and task family.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Kind {
    /// `half-cheetah` (randomised physics) or `cheetah-dir` (directions).
    HalfCheetah {
        /// The direction-task family.
        directions: bool,
    },
    /// `pusher` or `sparse-pusher`.
    Pusher {
        /// The sparse reward.
        sparse: bool,
    },
    /// `ant-dir`.
    Ant,
}

impl Kind {
    /// The plant's name.
    fn name(self) -> &'static str {
        match self {
            Kind::HalfCheetah { directions: false } => "half-cheetah",
            Kind::HalfCheetah { directions: true } => "cheetah-dir",
            Kind::Pusher { sparse: false } => "pusher",
            Kind::Pusher { sparse: true } => "sparse-pusher",
            Kind::Ant => "ant-dir",
        }
    }

    /// Gymnasium's MJCF file.
    fn file(self) -> &'static str {
        match self {
            Kind::HalfCheetah { .. } => "half_cheetah.xml",
            Kind::Pusher { .. } => "pusher_v5.xml",
            Kind::Ant => "ant.xml",
        }
    }

    /// Steps per episode.
    fn max_steps(self) -> usize {
        match self {
            Kind::HalfCheetah { directions: false } => half_cheetah::MAX_STEPS,
            Kind::HalfCheetah { directions: true } => half_cheetah::DIRECTION_MAX_STEPS,
            Kind::Pusher { .. } => pusher::MAX_STEPS,
            Kind::Ant => ant::MAX_STEPS,
        }
    }
}

/// A task of a MuJoCo plant, parsed from its name.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct MjTask {
    /// The name, as [`super::by_name`] accepts it back.
    name: String,
    /// `Some(seed)`: the reference's random physics of that seed; `None`: nominal.
    physics: Option<u64>,
    /// The reward: direction or goal angle included.
    reward: Task,
}

impl MjTask {
    /// The name of the task.
    fn name(&self) -> String {
        self.name.clone()
    }
}

/// A MuJoCo plant: one of [`Kind`] in one task.
#[derive(Clone, Debug)]
pub struct MujocoPlant {
    kind: Kind,
    task: MjTask,
    reward: Task,
    sim: Sim,
    /// `qpos ++ qvel ++` what the plant observes beyond them (see each plant's state names).
    state: Vec<f64>,
    steps: usize,
    /// Why the episode ended early, if the simulation diverged.
    fault: Option<String>,
    /// Bodies the observation reads (per kind).
    bodies: Vec<usize>,
}

impl MujocoPlant {
    /// Plant `kind` in the task named `task`.
    pub(crate) fn new(kind: Kind, task: &str) -> Result<Self> {
        let task = match kind {
            Kind::HalfCheetah { directions } => half_cheetah::parse_task(task, directions)?,
            Kind::Pusher { sparse } => pusher::parse_task(task, sparse)?,
            Kind::Ant => ant::parse_task(task)?,
        };
        let sim = Sim::new(model_for(kind.file(), task.physics)?, kind == Kind::Ant);
        let bodies = match kind {
            Kind::HalfCheetah { .. } => Vec::new(),
            Kind::Pusher { .. } => pusher::BODIES
                .iter()
                .map(|b| sim.body(b))
                .collect::<Result<_>>()?,
            Kind::Ant => vec![sim.body(ant::TORSO)?],
        };
        let mut p = Self {
            kind,
            reward: task.reward,
            task,
            sim,
            state: Vec::new(),
            steps: 0,
            fault: None,
            bodies,
        };
        let (qpos, qvel) = (p.sim.qpos0(), vec![0.0; p.sim.qvel().len()]);
        p.start(&qpos, &qvel);
        Ok(p)
    }

    /// The model's position and velocity dimensions.
    fn dims(&self) -> (usize, usize) {
        (self.sim.qpos().len(), self.sim.qvel().len())
    }

    /// A new episode at `qpos`, `qvel`, the observed extras those of the fresh kinematics.
    fn start(&mut self, qpos: &[f64], qvel: &[f64]) {
        self.sim.set(qpos, qvel);
        self.steps = 0;
        self.fault = None;
        let extras = self.extras(None);
        self.state = [self.sim.qpos(), self.sim.qvel(), &extras].concat();
    }

    /// What the plant observes beyond `qpos` and `qvel`, after a step from `before` (the state it started
    /// from) or after a reset (`None`).
    fn extras(&self, before: Option<&[f64]>) -> Vec<f64> {
        let dt = self.dt();
        match self.kind {
            Kind::HalfCheetah { .. } => {
                vec![before.map_or(0.0, |b| (self.sim.qpos()[0] - b[0]) / dt)]
            }
            Kind::Pusher { .. } => self.bodies.iter().flat_map(|&b| self.sim.xpos(b)).collect(),
            Kind::Ant => {
                let torso = self.sim.xpos(self.bodies[0]);
                let (nq, nv) = self.dims();
                let v = match before {
                    // The torso's frame position before the step is the state's `torso_x, torso_y`.
                    Some(b) => [
                        (torso[0] - b[nq + nv + 2]) / dt,
                        (torso[1] - b[nq + nv + 3]) / dt,
                    ],
                    None => [0.0, 0.0],
                };
                [&v[..], &torso[..2], &self.sim.clipped_contact_forces()].concat()
            }
        }
    }
}

/// Leaked names for a plant's CSV columns, built once.
fn leak_names(names: Vec<String>) -> &'static [&'static str] {
    Box::leak(
        names
            .into_iter()
            .map(|s| &*Box::leak(s.into_boxed_str()))
            .collect::<Vec<_>>()
            .into_boxed_slice(),
    )
}

/// `prefix0`, `prefix1`, … `prefix{n−1}` starting at `from`.
pub(crate) fn numbered(prefix: &str, from: usize, to: usize) -> Vec<String> {
    (from..to).map(|i| format!("{prefix}{i}")).collect()
}

/// Gymnasium's locomotion reset: `qpos0 + U(−0.1, 0.1)` and `0.1·N(0, 1)` per velocity component.
fn noisy_reset(sim: &Sim, r: &mut ChaCha8Rng) -> (Vec<f64>, Vec<f64>) {
    use rand_distr::{Distribution, StandardNormal};
    let qpos = sim
        .qpos0()
        .iter()
        .map(|q| q + uniform(r, -RESET_NOISE, RESET_NOISE))
        .collect();
    let qvel = (0..sim.qvel().len())
        .map(|_| {
            let z: f64 = StandardNormal.sample(r);
            RESET_NOISE * z
        })
        .collect();
    (qpos, qvel)
}

/// A uniform draw from `[lo, hi]` for the reset distributions.
pub(crate) fn uniform(r: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    r.random_range(lo..=hi)
}

impl Plant for MujocoPlant {
    fn name(&self) -> &'static str {
        self.kind.name()
    }

    fn task(&self) -> String {
        self.task.name()
    }

    fn state_names(&self) -> &'static [&'static str] {
        match self.kind {
            Kind::HalfCheetah { .. } => half_cheetah::state_names(),
            Kind::Pusher { .. } => pusher::state_names(),
            Kind::Ant => ant::state_names(),
        }
    }

    fn obs_names(&self) -> &'static [&'static str] {
        match self.kind {
            Kind::HalfCheetah { .. } => half_cheetah::obs_names(),
            Kind::Pusher { .. } => pusher::obs_names(),
            Kind::Ant => ant::obs_names(),
        }
    }

    fn action_names(&self) -> &'static [&'static str] {
        match self.kind {
            Kind::HalfCheetah { .. } => half_cheetah::ACTION_NAMES,
            Kind::Pusher { .. } => pusher::ACTION_NAMES,
            Kind::Ant => ant::ACTION_NAMES,
        }
    }

    fn dt(&self) -> f64 {
        self.sim.timestep() * FRAME_SKIP as f64
    }

    fn max_steps(&self) -> usize {
        self.kind.max_steps()
    }

    fn reward_task(&self) -> Task {
        self.reward
    }

    fn set_action_cost(&mut self, cost: f32) {
        self.reward = self.reward.with_action_cost(cost);
    }

    fn reset_mean(&self) -> Vec<f64> {
        let mut p = self.clone();
        let (qpos, qvel) = match self.kind {
            Kind::Pusher { .. } => pusher::reset_mean(&self.sim),
            Kind::HalfCheetah { .. } | Kind::Ant => (self.sim.qpos0(), vec![0.0; self.dims().1]),
        };
        p.start(&qpos, &qvel);
        p.state
    }

    fn reset(&mut self, seed: u64) {
        let mut r = rng(seed, RESET_STREAM);
        let (qpos, qvel) = match self.kind {
            Kind::HalfCheetah { .. } | Kind::Ant => noisy_reset(&self.sim, &mut r),
            Kind::Pusher { .. } => pusher::reset(&self.sim, &mut r),
        };
        self.start(&qpos, &qvel);
    }

    fn seed_noise(&mut self, _seed: u64) {}

    fn state(&self) -> &[f64] {
        &self.state
    }

    fn set_state(&mut self, state: &[f64]) -> Result<()> {
        let name = self.name();
        let n = self.state_dim();
        if state.len() != n {
            bail!("{name} state needs {n} values, got {}", state.len());
        }
        if let Some(i) = state.iter().position(|v| !v.is_finite()) {
            bail!("{name} state component {i} is not finite ({})", state[i]);
        }
        let (nq, nv) = self.dims();
        self.sim.set(&state[..nq], &state[nq..nq + nv]);
        self.state = state.to_vec();
        self.steps = 0;
        self.fault = None;
        Ok(())
    }

    fn steps(&self) -> usize {
        self.steps
    }

    fn observe(&self) -> Vec<f64> {
        let (nq, nv) = self.dims();
        let (qpos, qvel, extras) = (
            &self.state[..nq],
            &self.state[nq..nq + nv],
            &self.state[nq + nv..],
        );
        match self.kind {
            Kind::HalfCheetah { .. } => [extras, &qpos[1..], qvel].concat(),
            Kind::Pusher { .. } => [&qpos[..7], &qvel[..7], extras].concat(),
            Kind::Ant => [&extras[..2], &qpos[2..], qvel, &extras[4..]].concat(),
        }
    }

    fn observe_noisy(&mut self) -> Vec<f64> {
        self.observe()
    }

    fn step(&mut self, action: &[f64]) -> Step {
        if self.fault.is_some() {
            return Step {
                reward: 0.0,
                done: true,
            };
        }
        let before = std::mem::take(&mut self.state);
        if let Err(why) = self.sim.step(action) {
            self.fault = Some(format!(
                "the {} simulation diverged at step {} ({why}): the episode ends there",
                self.name(),
                self.steps + 1
            ));
            // Back to the last finite state; the step is not counted.
            let (nq, nv) = self.dims();
            self.sim.set(&before[..nq], &before[nq..nq + nv]);
            self.state = before;
            return Step {
                reward: 0.0,
                done: true,
            };
        }
        let extras = self.extras(Some(&before));
        self.state = [self.sim.qpos(), self.sim.qvel(), &extras].concat();
        self.steps += 1;
        let obs: Vec<f32> = self.observe().iter().map(|&v| v as f32).collect();
        let a: Vec<f32> = (0..self.action_dim())
            .map(|i| action_component(action, i) as f32)
            .collect();
        Step {
            reward: f64::from(self.reward.reward(&obs, &a)),
            done: self.reward.terminated(&obs) || self.steps >= self.max_steps(),
        }
    }

    fn state_from_obs(&self, obs: &[f64]) -> Vec<f64> {
        let g = |i: usize| obs.get(i).copied().unwrap_or(0.0);
        let (nq, nv) = self.dims();
        match self.kind {
            Kind::HalfCheetah { .. } => {
                let mut s = vec![0.0; nq + nv + 1];
                for i in 1..nq + nv {
                    s[i] = g(i);
                }
                s[nq + nv] = g(0);
                s
            }
            Kind::Pusher { .. } => pusher::state_from_obs(&self.sim, &self.bodies, obs),
            Kind::Ant => {
                let mut s = vec![0.0; self.state_dim()];
                // qpos[2..], qvel from the observation; x, y (not observed) at 0, and the torso's frame
                // position there too.
                for i in 2..nq + nv {
                    s[i] = g(i);
                }
                s[nq + nv] = g(0);
                s[nq + nv + 1] = g(1);
                for (k, v) in s[nq + nv + 4..].iter_mut().enumerate() {
                    *v = g(nq + nv + k);
                }
                s
            }
        }
    }

    fn fault(&self) -> Option<String> {
        self.fault.clone()
    }

    fn boxed_clone(&self) -> Box<dyn Plant> {
        Box::new(self.clone())
    }
}
