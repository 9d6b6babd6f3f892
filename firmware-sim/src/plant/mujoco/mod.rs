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
//!   mapped onto each actuator's control range (`ctrl = (lo + hi)/2 + a·(hi − lo)/2`, exactly `a` for the symmetric ranges; the pusher's is ±2).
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
use pacoh_core::control::reward::{ANT_CONTACT_START, Task};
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

/// The model in `file` of `dir`, as loaded (nominal parameters).
fn load_nominal(dir: &std::path::Path, file: &str) -> Result<MjModel> {
    let path = dir.join(file);
    if !path.is_file() {
        bail!(
            "MuJoCo model file {} not found: run `bash scripts/setup.sh` (or point PACOH_MUJOCO_ASSETS at \
             Gymnasium's assets folder)",
            path.display()
        );
    }
    MjModel::from_xml(&path).with_context(|| format!("loading the MuJoCo model {}", path.display()))
}

/// Parsed models by file name.
type ModelCache = Vec<(&'static str, Arc<MjModel>)>;

/// Every nominal model, parsed once per process (a random task copies one and changes the copy).
static NOMINAL: LazyLock<Mutex<ModelCache>> = LazyLock::new(Default::default);

/// MuJoCo's warnings and errors, on standard error instead of its default console (standard output, where a
/// rollout writes its CSV) and `MUJOCO_LOG.TXT` in the working directory: each kind once per process (a
/// message's text up to MuJoCo's `Time = …` suffix, at most [`MAX_LOGGED`] kinds); information messages
/// are dropped.
fn log_to_stderr(message: &mujoco_rs::wrappers::mj_logging::MjLogMessage) {
    use mujoco_rs::wrappers::mj_logging::MjtLogLevel;
    use std::io::Write;
    static SEEN: Mutex<Vec<String>> = Mutex::new(Vec::new());
    if (message.level() as i32) < MjtLogLevel::mjLOG_WARNING as i32 {
        return;
    }
    let text = message.subject();
    let kind = text
        .split(" Time =")
        .next()
        .unwrap_or(text)
        .trim()
        .to_string();
    let mut seen = SEEN.lock().unwrap_or_else(|e| e.into_inner());
    if seen.len() < MAX_LOGGED && !seen.contains(&kind) {
        // A closed standard error is no reason to stop a simulation.
        let _ = writeln!(std::io::stderr(), "MuJoCo: {text}");
        seen.push(kind);
    }
}

/// Most kinds of MuJoCo message [`log_to_stderr`] prints.
const MAX_LOGGED: usize = 32;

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
    let m = Arc::new(load_nominal(&assets_dir(), file)?);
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
    /// Each actuator's control range as (centre, half-width), read once from the model.
    ctrl: Arc<[(f64, f64)]>,
}

impl Sim {
    /// A simulation of `model` at its reference configuration.
    fn new(model: Arc<MjModel>, forces: bool) -> Self {
        let ctrl = model
            .actuator_ctrlrange()
            .iter()
            .map(|&[lo, hi]| (0.5 * (lo + hi), 0.5 * (hi - lo)))
            .collect();
        let mut data = MjData::new(model);
        data.forward();
        Self { data, forces, ctrl }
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
        for (i, (c, &(mid, half))) in self
            .data
            .ctrl_mut()
            .iter_mut()
            .zip(self.ctrl.iter())
            .enumerate()
        {
            // Centre plus half-range times a: exactly `a` (or `2a`) for a symmetric range.
            *c = mid + action_component(action, i) * half;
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
        if let Some(i) = self
            .qpos()
            .iter()
            .chain(self.qvel())
            .position(|v| !v.is_finite())
        {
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

/// A MuJoCo plant (half-cheetah, pusher or ant, see the module docs) in one task; built by
/// [`super::by_name`].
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

    /// The MuJoCo model this plant steps: Gymnasium's, with the task's physics.
    pub fn model(&self) -> &MjModel {
        self.sim.model()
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
                // x (not observed) at 0.
                let mut s: Vec<f64> = (0..nq + nv)
                    .map(|i| if i == 0 { 0.0 } else { g(i) })
                    .collect();
                s.push(g(0));
                s
            }
            Kind::Pusher { .. } => pusher::state_from_obs(&self.sim, &self.bodies, obs),
            Kind::Ant => {
                // qpos[2..], qvel from the observation; x, y (not observed) at 0, and the torso's frame
                // position there too.
                let mut s: Vec<f64> = (0..nq + nv)
                    .map(|i| if i < 2 { 0.0 } else { g(i) })
                    .collect();
                s.extend([g(0), g(1), 0.0, 0.0]);
                s.extend((ANT_CONTACT_START..obs.len().max(ANT_CONTACT_START)).map(g));
                s.resize(self.state_dim(), 0.0);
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::{MUJOCO_PLANTS, by_name};

    /// `steps` steps of a fixed action pattern from reset `seed`: rewards and states.
    fn run(p: &mut dyn Plant, seed: u64, steps: usize) -> Vec<(f64, Vec<f64>)> {
        p.reset(seed);
        (0..steps)
            .map(|k| {
                let a: Vec<f64> = (0..p.action_dim())
                    .map(|i| (0.7 * k as f64 + i as f64).sin())
                    .collect();
                let r = p.step(&a).reward;
                (r, p.state().to_vec())
            })
            .collect()
    }

    #[test]
    fn episodes_are_determined_by_the_seed() {
        for &name in MUJOCO_PLANTS {
            let mut p = by_name(name, Some("random-3")).unwrap();
            let a = run(p.as_mut(), 4, 20);
            assert_eq!(a, run(p.as_mut(), 4, 20), "{name}");
            let mut q = by_name(name, Some("random-3")).unwrap();
            assert_eq!(a, run(q.as_mut(), 4, 20), "{name}: a second plant");
            assert_ne!(a, run(p.as_mut(), 5, 20), "{name}: another reset");
            // A clone goes on exactly as the original.
            p.reset(6);
            p.step(&vec![0.3; p.action_dim()]);
            let mut c = p.boxed_clone();
            let act = vec![-0.4; p.action_dim()];
            assert_eq!(p.step(&act), c.step(&act), "{name}");
            assert_eq!(p.state(), c.state(), "{name}");
        }
    }

    /// Mean and standard deviation of each component over `rows`.
    fn moments(rows: &[Vec<f64>]) -> (Vec<f64>, Vec<f64>) {
        let n = rows.len() as f64;
        let d = rows[0].len();
        let mean: Vec<f64> = (0..d)
            .map(|i| rows.iter().map(|r| r[i]).sum::<f64>() / n)
            .collect();
        let std = (0..d)
            .map(|i| (rows.iter().map(|r| (r[i] - mean[i]).powi(2)).sum::<f64>() / n).sqrt())
            .collect();
        (mean, std)
    }

    #[test]
    fn locomotion_resets_are_gymnasiums_noise_around_the_reference_pose() {
        for (name, nq, nv) in [("half-cheetah", 9, 9), ("ant-dir", 15, 14)] {
            let mut p = by_name(name, None).unwrap();
            let qpos0 = p.reset_mean()[..nq].to_vec();
            let draws: Vec<Vec<f64>> = (0..400)
                .map(|seed| {
                    p.reset(seed);
                    p.state()[..nq + nv].to_vec()
                })
                .collect();
            let (mean, std) = moments(&draws);
            for i in 0..nq {
                // U(−0.1, 0.1): within the bounds, mean 0, std 0.1/√3.
                assert!(
                    draws.iter().all(|d| (d[i] - qpos0[i]).abs() <= 0.1),
                    "{name} qpos {i}"
                );
                assert!(
                    (mean[i] - qpos0[i]).abs() < 0.012,
                    "{name} qpos {i}: {}",
                    mean[i]
                );
                assert!(
                    (std[i] - 0.1 / 3f64.sqrt()).abs() < 0.008,
                    "{name} qpos {i}: {}",
                    std[i]
                );
            }
            for i in nq..nq + nv {
                // 0.1·N(0, 1).
                assert!(mean[i].abs() < 0.02, "{name} qvel {i}: {}", mean[i]);
                assert!((std[i] - 0.1).abs() < 0.012, "{name} qvel {i}: {}", std[i]);
            }
            assert_eq!(p.steps(), 0);
        }
    }

    #[test]
    fn pusher_resets_put_the_object_in_its_box_away_from_the_goal() {
        let mut p = by_name("pusher", None).unwrap();
        let mut objects = Vec::new();
        for seed in 0..300 {
            p.reset(seed);
            let s = p.state();
            let (object, goal) = ([s[7], s[8]], [s[9], s[10]]);
            assert!((-0.3..=0.0).contains(&object[0]) && (-0.2..=0.2).contains(&object[1]));
            assert!(object[0].hypot(object[1]) > 0.17, "{object:?}");
            assert_eq!(goal, [0.0, 0.0]);
            assert!(s[11..18].iter().all(|v| v.abs() <= 0.005));
            assert_eq!(&s[18..22], &[0.0; 4]);
            objects.push(object.to_vec());
        }
        // Rejection leaves no draw within 0.17 m, so the mean moves away from the goal (x mean < −0.15).
        let (mean, _) = moments(&objects);
        assert!(mean[0] < -0.16 && mean[1].abs() < 0.03, "{mean:?}");
        // The observed object is the body at its slides' offset from its rest position.
        let obs = p.observe();
        let rest = p.reset_mean();
        let (dy, dx) = (p.state()[7] - rest[7], p.state()[8] - rest[8]);
        assert!((obs[17] - rest[25] - dx).abs() < 1e-12 && (obs[18] - rest[26] - dy).abs() < 1e-12);
    }

    #[test]
    fn rewards_at_known_states() {
        // Half-cheetah: with no action the reward is the forward velocity, which is x's change over dt.
        let mut p = by_name("half-cheetah", None).unwrap();
        p.reset(1);
        let x0 = p.state()[0];
        let r = p.step(&[0.0; 6]).reward;
        let v = (p.state()[0] - x0) / p.dt();
        assert_eq!(p.observe()[0], v);
        assert_eq!(r, f64::from(v as f32));
        // Backwards on cheetah-dir pays the opposite, less the (smaller) action cost.
        let mut back = by_name("cheetah-dir", Some("backward")).unwrap();
        back.reset(1);
        let a = [0.5; 6];
        let rb = back.step(&a).reward;
        let vb = back.observe()[0];
        assert!((rb - (-vb - 0.05 * 1.5)).abs() < 1e-5, "{rb} {vb}");
        // Pusher: the dense reward from the observed positions.
        let mut p = by_name("pusher", None).unwrap();
        p.reset(2);
        let r = p.step(&[0.0; 7]).reward;
        let o = p.observe();
        let d = |i: usize, j: usize| {
            ((0..3).map(|k| (o[i + k] - o[j + k]).powi(2)).sum::<f64>()).sqrt()
        };
        assert!((r + d(17, 20) + 0.5 * d(17, 14)).abs() < 1e-5, "{r}");
        // Sparse pusher: far from the object (it starts ≥ 0.17 m from the goal, the tip further) it pays
        // almost nothing; the action cost is 0.4·Σa².
        let mut s = by_name("sparse-pusher", None).unwrap();
        s.reset(2);
        let r0 = s.step(&[0.0; 7]).reward;
        assert!((0.0..0.5).contains(&r0), "{r0}");
        // Ant: standing still and healthy at the start, the step pays about the healthy reward.
        let mut ant = by_name("ant-dir", Some("angle90")).unwrap();
        ant.reset(3);
        let st = ant.step(&[0.0; 8]);
        let o = ant.observe();
        assert!(!st.done);
        let expected = o[1] + 1.0 - 5e-4 * o[29..].iter().map(|f| f * f).sum::<f64>();
        assert!(
            (st.reward - expected).abs() < 1e-4,
            "{} vs {expected}",
            st.reward
        );
    }

    #[test]
    fn the_ant_terminates_outside_its_healthy_heights() {
        let mut ant = by_name("ant-dir", None).unwrap();
        ant.reset(0);
        let mut s = ant.state().to_vec();
        s[2] = 1.5; // torso above 1 m (falling, but not 0.5 m in one step)
        ant.set_state(&s).unwrap();
        assert!(
            ant.reward_task()
                .terminated(&ant.observe().iter().map(|&v| v as f32).collect::<Vec<_>>())
        );
        assert!(ant.step(&[0.0; 8]).done);
    }

    #[test]
    fn random_tasks_scale_each_parameter_within_the_references_range() {
        for &name in &["half-cheetah", "pusher"] {
            let build = |task: &str| MujocoPlant::new(kind_of(name), task).unwrap();
            let (n, r) = (build("default"), build("random-11"));
            let ratios = |a: &[f64], b: &[f64]| -> Vec<f64> {
                a.iter()
                    .zip(b)
                    .filter(|(x, _)| **x != 0.0)
                    .map(|(x, y)| y / x)
                    .collect()
            };
            let (nm, rm) = (n.model(), r.model());
            for (what, ratios, base) in [
                (
                    "mass",
                    ratios(nm.body_mass(), rm.body_mass()),
                    BODY_FACTOR_BASE,
                ),
                (
                    "inertia",
                    ratios(
                        nm.body_inertia().as_flattened(),
                        rm.body_inertia().as_flattened(),
                    ),
                    BODY_FACTOR_BASE,
                ),
                (
                    "friction",
                    ratios(
                        nm.geom_friction().as_flattened(),
                        rm.geom_friction().as_flattened(),
                    ),
                    BODY_FACTOR_BASE,
                ),
                (
                    "damping",
                    ratios(nm.dof_damping(), rm.dof_damping()),
                    DAMPING_FACTOR_BASE,
                ),
            ] {
                assert!(ratios.len() >= 3, "{name} {what}");
                let (lo, hi) = (base.powf(-FACTOR_LIMIT), base.powf(FACTOR_LIMIT));
                assert!(
                    ratios.iter().all(|q| (lo..=hi).contains(q)),
                    "{name} {what}: {ratios:?}"
                );
                // One factor per element, not one for all.
                assert!(
                    ratios.iter().any(|q| (q - ratios[0]).abs() > 1e-6),
                    "{name} {what}"
                );
            }
            // The nominal model is left alone, and a zero (the world's mass) stays zero.
            assert_eq!(rm.body_mass()[0], 0.0);
            assert_eq!(nm.body_mass(), build("default").model().body_mass());
        }
        // Over many tasks the exponents cover their range: log_1.5 of the first body's mass factor.
        let n = MujocoPlant::new(Kind::HalfCheetah { directions: false }, "default").unwrap();
        let exps: Vec<f64> = (0..200)
            .map(|k| {
                let r = MujocoPlant::new(
                    Kind::HalfCheetah { directions: false },
                    &format!("random-{k}"),
                )
                .unwrap();
                (r.model().body_mass()[1] / n.model().body_mass()[1]).ln() / BODY_FACTOR_BASE.ln()
            })
            .collect();
        let (lo, hi) = exps
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), &e| (a.min(e), b.max(e)));
        assert!(lo < -2.7 && hi > 2.7, "{lo} {hi}");
        let mean = exps.iter().sum::<f64>() / exps.len() as f64;
        assert!(mean.abs() < 0.4, "{mean}");
    }

    /// The kind of a MuJoCo plant's name.
    fn kind_of(name: &str) -> Kind {
        match name {
            "half-cheetah" => Kind::HalfCheetah { directions: false },
            "cheetah-dir" => Kind::HalfCheetah { directions: true },
            "pusher" => Kind::Pusher { sparse: false },
            "sparse-pusher" => Kind::Pusher { sparse: true },
            _ => Kind::Ant,
        }
    }

    #[test]
    fn the_state_of_an_observation_observes_the_same() {
        for &name in MUJOCO_PLANTS {
            let mut p = by_name(name, Some("random-2")).unwrap();
            p.reset(8);
            for _ in 0..5 {
                p.step(&vec![0.6; p.action_dim()]);
            }
            let obs = p.observe();
            let mut q = p.boxed_clone();
            q.set_state(&p.state_from_obs(&obs)).unwrap();
            assert_eq!(q.observe(), obs, "{name}");
        }
        // Half-cheetah: x does not matter, so from the state of the observation it steps the same.
        let mut p = by_name("half-cheetah", None).unwrap();
        p.reset(8);
        p.step(&[0.6; 6]);
        let mut q = p.boxed_clone();
        let s = p.state().to_vec();
        p.set_state(&s).unwrap();
        q.set_state(&p.state_from_obs(&p.observe())).unwrap();
        p.step(&[-0.2; 6]);
        q.step(&[-0.2; 6]);
        let (a, b) = (p.observe(), q.observe());
        assert!(
            a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-9),
            "{a:?} {b:?}"
        );
    }

    #[test]
    fn a_diverging_simulation_ends_the_episode_and_keeps_its_last_state() {
        let mut p = by_name("half-cheetah", None).unwrap();
        p.reset(0);
        let mut s = p.state().to_vec();
        s[12] = 1e12; // a joint spinning absurdly fast
        p.set_state(&s).unwrap();
        let st = p.step(&[0.0; 6]);
        assert!(st.done && st.reward == 0.0, "{st:?}");
        let why = p.fault().expect("a fault");
        assert!(
            why.contains("diverged at step 1") && why.contains("MuJoCo"),
            "{why}"
        );
        assert_eq!(p.state(), &s[..], "the last finite state is kept");
        assert_eq!(p.steps(), 0);
        // The episode stays over until the next reset.
        assert!(p.step(&[0.0; 6]).done);
        p.reset(0);
        assert!(p.fault().is_none());
        assert!(!p.step(&[0.0; 6]).done);
    }

    #[test]
    fn a_rollout_replays_actions_on_a_mujoco_plant() {
        let mut p = by_name("sparse-pusher", Some("random-1")).unwrap();
        let init = p.reset_mean();
        let actions: Vec<Vec<f64>> = (0..30).map(|k| vec![(k as f64 * 0.2).sin(); 7]).collect();
        let traj = crate::rollout::rollout(p.as_mut(), &init, &actions, None).unwrap();
        let mut csv = Vec::new();
        crate::rollout::write_csv(&traj, &mut csv).unwrap();
        let text = String::from_utf8(csv).unwrap();
        let header = text.lines().next().unwrap();
        assert!(
            header.contains("qpos_obj_slidex") && header.contains("obs_tips_arm_x"),
            "{header}"
        );
        assert!(header.ends_with("shoulder_pan,shoulder_lift,upper_arm_roll,elbow_flex,forearm_roll,wrist_flex,wrist_roll,reward,done"), "{header}");
        assert!(text.lines().count() > 30);
        // The same actions from the same state give the same trajectory.
        let mut q = by_name("sparse-pusher", Some("random-1")).unwrap();
        let again = crate::rollout::rollout(q.as_mut(), &init, &actions, None).unwrap();
        let mut csv2 = Vec::new();
        crate::rollout::write_csv(&again, &mut csv2).unwrap();
        assert_eq!(text.as_bytes(), &csv2[..]);
    }

    #[test]
    fn a_missing_model_file_says_what_to_run() {
        let dir = tempfile::tempdir().unwrap();
        let e = load_nominal(dir.path(), "half_cheetah.xml")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("half_cheetah.xml") && e.contains("bash scripts/setup.sh"),
            "{e}"
        );
        assert!(!e.contains('\n'), "{e}");
    }

    #[test]
    fn task_names_round_trip_and_bad_ones_name_the_choices() {
        for (plant, task) in [
            ("cheetah-dir", "backward"),
            ("cheetah-dir", "random-4"),
            ("ant-dir", "angle45"),
            ("ant-dir", "random-9"),
            ("sparse-pusher", "random-1"),
        ] {
            assert_eq!(by_name(plant, Some(task)).unwrap().task(), task);
        }
        assert_eq!(
            by_name("ant-dir", Some("angle450")).unwrap().reward_task(),
            by_name("ant-dir", Some("angle90")).unwrap().reward_task()
        );
        for (plant, task, hint) in [
            ("cheetah-dir", "sideways", "backward"),
            ("ant-dir", "angleX", "angle<degrees>"),
            ("half-cheetah", "forward", "random-<seed>"),
        ] {
            let e = by_name(plant, Some(task)).err().unwrap().to_string();
            assert!(e.contains(task) && e.contains(hint), "{e}");
        }
        // Random directions take both signs; random angles spread over the circle.
        let dirs: Vec<f32> = (0..20)
            .map(|k| {
                match by_name("cheetah-dir", Some(&format!("random-{k}")))
                    .unwrap()
                    .reward_task()
                {
                    Task::HalfCheetah { direction, .. } => direction,
                    t => panic!("{t:?}"),
                }
            })
            .collect();
        assert!(dirs.contains(&1.0) && dirs.contains(&-1.0));
    }

    #[test]
    fn task_sets_are_fixed_draws_within_their_range() {
        let set = ant::TaskSet::parse("30@4:0-90").unwrap();
        let names = set.names();
        assert_eq!(names, set.names());
        assert_ne!(names, ant::TaskSet::parse("30@5:0-90").unwrap().names());
        let degrees: Vec<f64> = names
            .iter()
            .map(|n| n["angle".len()..].parse().unwrap())
            .collect();
        assert!(
            degrees.iter().all(|d| (0.0..90.0).contains(d)),
            "{degrees:?}"
        );
        assert!(degrees.iter().any(|&d| d < 30.0) && degrees.iter().any(|&d| d > 60.0));
        for n in &names {
            by_name("ant-dir", Some(n)).unwrap();
        }
        for bad in ["0", "x", "5@y", "5:90-10", "5:0-400", "5:10"] {
            let e = ant::TaskSet::parse(bad).unwrap_err().to_string();
            assert!(e.contains(bad) && e.contains("<count>"), "{e}");
        }
    }
}
