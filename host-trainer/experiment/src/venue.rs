//! Where an episode runs: in process on the host (the agent acts on every observation), in process with
//! the car's own planner on the agent's exported model image, or through the virtual MCU over the serial
//! protocol (the image flashed, the episode started and its log pulled back as on the real car), or on the
//! Cortex-M4F firmware in QEMU (each control step one exchange over its UART). The last three give the same
//! returns when the planner is the firmware's.

use std::time::Instant;

use anyhow::{Context, Result, bail};
use firmware_sim::oracle::run_episode;
use firmware_sim::plant::{self, Plant};
use firmware_sim::vmcu::{Loopback, VirtualMcu, erased_flash};
use pacoh_core::control::icem::{Icem, IcemConfig};
use pacoh_core::device::presets::{CAR_PLAN_DIM, CarPlanner, PRESETS};
use pacoh_core::link::client::Link;
use pacoh_core::link::protocol::{PolicyKind, Request, Response};

use crate::agents::{Agent, AgentKind};
use crate::config::ExperimentConfig;
use crate::progress::Progress;
use crate::seeds::Seeds;
use crate::transition::Transition;

/// The outcome of one episode.
#[derive(Clone, Debug)]
pub struct Episode {
    /// Sum of rewards.
    pub ret: f64,
    /// Steps taken.
    pub steps: usize,
    /// Wall time (s).
    pub seconds: f64,
    /// Its transitions, in order.
    pub transitions: Vec<Transition>,
}

/// A place where episodes run.
pub trait Venue {
    /// Runs episode `episode_seed` of `agent` on `plant`.
    fn run(
        &mut self,
        agent: &mut dyn Agent,
        plant: &mut dyn Plant,
        episode_seed: u64,
        progress: &Progress,
    ) -> Result<Episode>;
}

/// The venue of `kind`'s episodes on test task `task` in experiment `cfg`.
pub fn for_agent(cfg: &ExperimentConfig, kind: AgentKind, task: &str) -> Result<Box<dyn Venue>> {
    let e = &cfg.experiment;
    if !(cfg.on_car() && kind.runs_on_the_car()) {
        return Ok(Box::new(InProcess {
            like_the_car: cfg.on_car(),
        }));
    }
    let integer = e.integer.then(IntegerPath::default);
    if e.via_qemu {
        let mut q = Qemu::boot(task, kind, e.exploration_scale)?;
        q.integer = integer;
        return Ok(Box::new(q));
    }
    if e.via_firmware {
        // The car's firmware built for the experiment's networks (the config check allows the presets only).
        let width = cfg.model.hidden.first().copied().unwrap_or(0);
        let preset = PRESETS
            .into_iter()
            .find(|p| usize::from(p.width) == width)
            .context("the car's firmware runs 2×32 or 2×64 ensembles")?;
        let arch = preset.arch(cfg.model.activation.into());
        let mcu = VirtualMcu::with_arch(
            plant::by_name(&e.env, Some(task))?,
            erased_flash(),
            Some(arch),
        )
        .with_planner(cfg.planner)?;
        let mut link = Link::new(Loopback::new(mcu), 1);
        link.timeout = std::time::Duration::from_millis(50);
        return Ok(Box::new(Firmware {
            link,
            next_seq: 0,
            exploration_scale: e.exploration_scale,
            integer,
        }));
    }
    let mut venue = CarPlannerInProcess::new(cfg.planner)?;
    venue.integer = integer;
    Ok(Box::new(venue))
}

/// Runs one episode in process, `act` choosing every action; the last observation is read from the sensors
/// when the episode stands for one on the car.
fn in_process(
    plant: &mut dyn Plant,
    episode_seed: u64,
    like_the_car: bool,
    progress: &Progress,
    mut act: impl FnMut(&[f32], &dyn Plant, usize, &mut [f32]) -> Result<()>,
) -> Result<Episode> {
    let da = plant.action_dim();
    let mut last: Option<(Vec<f32>, Vec<f32>)> = None;
    let mut transitions = Vec::new();
    let mut t = 0usize;
    let mut failed: Option<anyhow::Error> = None;
    let r = run_episode(plant, Seeds::reset(episode_seed, like_the_car), |obs, p| {
        if let Some((o, a)) = last.take() {
            transitions.push(Transition {
                obs: o,
                action: a,
                next_obs: obs.to_vec(),
            });
        }
        let mut a = vec![0.0f32; da];
        // After a failure the remaining steps hold still; the episode is reported as failed.
        if failed.is_none()
            && let Err(e) = act(obs, p, t, &mut a)
        {
            failed = Some(e);
        }
        t += 1;
        progress.tick();
        last = Some((obs.to_vec(), a.clone()));
        a
    });
    // A plant whose simulation diverged did not take its last step: that step is no transition.
    if let Some(why) = plant.fault() {
        last = None;
        progress.println(&format!(
            "warning: {why}; its {} transitions before are kept",
            transitions.len()
        ));
    }
    if let Some((o, a)) = last.take() {
        let next = if like_the_car {
            plant.observe_noisy()
        } else {
            plant.observe()
        };
        transitions.push(Transition {
            obs: o,
            action: a,
            next_obs: next.iter().map(|&v| v as f32).collect(),
        });
    }
    if let Some(e) = failed {
        return Err(e.context(format!("the episode of seed {episode_seed}")));
    }
    Ok(Episode {
        ret: r.episode_return,
        steps: r.steps,
        seconds: r.seconds,
        transitions,
    })
}

/// What the car runs in an episode: the agent's `image`, flashed over `link`, planned with optimism `beta`;
/// or, while the agent has no model, the car's colored-noise exploration of std `scale`.
fn car_policy<S: std::io::Read + std::io::Write>(
    link: &mut Link<S>,
    image: Option<Vec<u8>>,
    beta: f32,
    scale: f32,
) -> Result<PolicyKind> {
    Ok(match image {
        Some(img) => {
            link.flash(&img, |_, _| {})?;
            PolicyKind::Model { beta }
        }
        None => PolicyKind::Random { beta: 2.0, scale },
    })
}

/// In process on the host: the agent acts on every observation.
pub struct InProcess {
    /// The plant resets (and the last observation is read) as on the car, so that the episodes match those
    /// of agents that run on it.
    pub like_the_car: bool,
}

impl Venue for InProcess {
    fn run(
        &mut self,
        agent: &mut dyn Agent,
        plant: &mut dyn Plant,
        episode_seed: u64,
        progress: &Progress,
    ) -> Result<Episode> {
        let reset = Seeds::reset(episode_seed, self.like_the_car);
        agent.begin_episode(episode_seed, reset)?;
        in_process(
            plant,
            episode_seed,
            self.like_the_car,
            progress,
            |obs, p, t, a| agent.act(obs, p, t, a),
        )
    }
}

/// In process with the car's own planner (`pacoh_core::device::presets::CarPlanner`) on the agent's model image;
/// the agent acts itself only while it has no model (exploration). A GrBAL image adapts on the episode's
/// transitions as the firmware logs them (the observation, the action applied, the next observation), with
/// memory for a window as long as the virtual MCU's log ring.
pub struct CarPlannerInProcess {
    planner: CarPlanner<Vec<f32>>,
    /// The integer path, `None` when planning on the f32 ensemble.
    integer: Option<IntegerPath>,
}

impl CarPlannerInProcess {
    /// The car's planner configured by `cfg`.
    pub fn new(cfg: IcemConfig) -> Result<Self> {
        cfg.check(CAR_PLAN_DIM)
            .map_err(|err| anyhow::anyhow!("planner: {err}"))?;
        let storage = vec![0.0f32; Icem::<Vec<f32>>::storage_len(&cfg, CAR_PLAN_DIM)];
        let grbal =
            vec![
                0.0f32;
                pacoh_core::device::grbal::grbal_storage_len(64, firmware_sim::vmcu::LOG_CAPACITY)
            ];
        let planner = CarPlanner::new(cfg, storage, 0)
            .map_err(|err| anyhow::anyhow!("planner: {err}"))?
            .with_grbal(grbal);
        Ok(Self {
            planner,
            integer: None,
        })
    }

    /// The planner on the integer copy of every image ([`IntegerPath`]).
    pub fn integer(mut self) -> Self {
        self.integer = Some(IntegerPath::default());
        self
    }
}

/// The integer path of the car's venues (`experiment.integer`): every exported planning image replaced by
/// its integer copy (format version 4, `pacoh_learn::formats::integer`), calibrated on the model inputs of
/// the transitions the venue ran before; after every episode, the integer and the f32 ensembles of the image
/// it ran scored on that episode's transitions (which the image never saw), one line to the progress output.
#[derive(Clone, Debug, Default)]
pub struct IntegerPath {
    inputs: Vec<Vec<f32>>,
}

impl IntegerPath {
    /// The image the car runs: `image`'s integer copy, or `image` itself when it carries an actor or is a
    /// GrBAL image (those have no integer form).
    pub fn image(&self, image: Option<Vec<u8>>) -> Result<Option<Vec<u8>>> {
        let Some(img) = image else { return Ok(None) };
        let plain = pacoh_core::ModelImage::parse(&img)?;
        if plain.actor().is_some() || plain.grbal().is_some() {
            return Ok(Some(img));
        }
        pacoh_learn::formats::integer::integer_image(
            &img,
            &self.inputs,
            pacoh_learn::formats::integer::DEFAULT_MARGIN,
        )
        .map(Some)
    }

    /// After an episode that ran `image`: the accuracy line, and the episode's inputs kept for the next
    /// calibration.
    pub fn after_episode(&mut self, image: Option<&[u8]>, ep: &Episode, progress: &Progress) {
        let samples: Vec<(Vec<f32>, Vec<f32>)> = ep
            .transitions
            .iter()
            .map(|t| {
                let x: Vec<f32> = t.obs.iter().chain(&t.action).copied().collect();
                (x, t.next_obs.clone())
            })
            .collect();
        if let Some(img) =
            image.filter(|i| pacoh_core::ModelImage::parse(i).is_ok_and(|m| m.quant().is_some()))
            && let Ok(a) = pacoh_learn::formats::integer::integer_accuracy(img, &samples)
        {
            progress.println(&format!(
                "integer model on the episode's {} transitions (units of the output std): RMSE f32 {:.4} int {:.4}; mean gap {:.5}; epistemic std f32 {:.4}, gap {:.5}",
                a.transitions, a.rmse_f32, a.rmse_int, a.mean_gap, a.std_f32, a.std_gap
            ));
        }
        self.inputs.extend(samples.into_iter().map(|(x, _)| x));
    }
}

/// The image an episode runs, through the integer path when there is one.
fn episode_image(integer: Option<&IntegerPath>, image: Option<Vec<u8>>) -> Result<Option<Vec<u8>>> {
    match integer {
        Some(path) => path.image(image),
        None => Ok(image),
    }
}

impl Venue for CarPlannerInProcess {
    fn run(
        &mut self,
        agent: &mut dyn Agent,
        plant: &mut dyn Plant,
        episode_seed: u64,
        progress: &Progress,
    ) -> Result<Episode> {
        let image = episode_image(self.integer.as_ref(), agent.export()?)?;
        agent.begin_episode(episode_seed, Seeds::reset(episode_seed, true))?;
        pacoh_core::device::firmware::ModelPolicy::reset(&mut self.planner, episode_seed);
        let parsed = image
            .as_deref()
            .map(pacoh_core::ModelImage::parse)
            .transpose()?;
        let beta = agent.car_beta();
        let planner = &mut self.planner;
        // The episode's records as the car's log holds them, for a GrBAL image's adaptation.
        let mut log: Vec<pacoh_core::link::log::Transition> = Vec::new();
        let mut prev: Option<(Vec<f32>, Vec<f32>)> = None;
        let ep = in_process(
            plant,
            episode_seed,
            true,
            progress,
            |obs, p, t, act| match &parsed {
                Some(img) => {
                    if let Some((o, a)) = prev.take() {
                        log.extend(pacoh_core::link::log::Transition::new(
                            0, t as u32, &o, &a, obs, false,
                        ));
                    }
                    let recent = pacoh_core::link::log::Recent::new(&log, &[]);
                    // The firmware holds still when it cannot plan, and so does this copy of it.
                    if !pacoh_core::device::firmware::ModelPolicy::act(
                        planner, img, obs, beta, recent, act,
                    ) {
                        act.iter_mut().for_each(|v| *v = 0.0);
                    }
                    act.iter_mut().for_each(|v| *v = v.clamp(-1.0, 1.0));
                    prev = Some((obs.to_vec(), act.to_vec()));
                    Ok(())
                }
                None => agent.act(obs, p, t, act),
            },
        )?;
        if let Some(path) = self.integer.as_mut() {
            path.after_episode(image.as_deref(), &ep, progress);
        }
        Ok(ep)
    }
}

/// Through the virtual MCU over the serial protocol: the agent's image flashed, the episode planned (or
/// acted by the actor) on the car, the log pulled back.
pub struct Firmware {
    link: Link<Loopback>,
    next_seq: u32,
    exploration_scale: f32,
    /// The integer path, if the experiment runs it.
    pub integer: Option<IntegerPath>,
}

impl Venue for Firmware {
    fn run(
        &mut self,
        agent: &mut dyn Agent,
        plant: &mut dyn Plant,
        episode_seed: u64,
        progress: &Progress,
    ) -> Result<Episode> {
        let image = episode_image(self.integer.as_ref(), agent.export()?)?;
        let t0 = Instant::now();
        let l = &mut self.link;
        let policy = car_policy(l, image.clone(), agent.car_beta(), self.exploration_scale)?;
        match l.call(&Request::StartEpisode {
            policy,
            seed: episode_seed,
            max_steps: plant.max_steps() as u32,
        })? {
            Response::Ack => {}
            r => bail!("the car did not start the episode: {r:?}"),
        }
        let pulled = l.pull_logs(self.next_seq)?;
        if pulled.missing > 0 {
            bail!("{} log records were lost on the car", pulled.missing);
        }
        self.next_seq = pulled.next_seq;
        l.release_logs(self.next_seq)?;
        let transitions = pulled
            .records
            .iter()
            .map(|t| Transition {
                obs: t.obs.to_vec(),
                action: t.action.to_vec(),
                next_obs: t.next_obs.to_vec(),
            })
            .collect();
        let summary = l
            .stream_mut()
            .mcu
            .episodes
            .last()
            .cloned()
            .context("the virtual MCU reported no episode")?;
        let ep = Episode {
            ret: summary.episode_return,
            steps: summary.steps as usize,
            seconds: t0.elapsed().as_secs_f64(),
            transitions,
        };
        if let Some(path) = self.integer.as_mut() {
            path.after_episode(image.as_deref(), &ep, progress);
        }
        Ok(ep)
    }
}

/// On the Cortex-M4F firmware in QEMU (the serial-link build, 2×32 ReLU ensembles): the agent's image
/// flashed over the emulated UART, the plant stepped here, each control step one exchange with the
/// firmware, which plans with its compiled-in iCEM (`presets::DEVICE_PLAN`).
pub struct Qemu {
    link: Link<std::os::unix::net::UnixStream>,
    /// The QEMU process (stopped when this is dropped).
    _qemu: firmware_sim::hil::QemuLink,
    exploration_scale: f32,
    /// The integer path, if the experiment runs it.
    pub integer: Option<IntegerPath>,
}

impl Qemu {
    /// Builds the serial-link firmware (once; cargo caches it) and boots it for the episodes of `kind` on
    /// test task `task`.
    pub fn boot(task: &str, kind: AgentKind, exploration_scale: f32) -> Result<Self> {
        let preset = pacoh_core::device::presets::Preset::by_name("car-2x32")
            .context("the car-2x32 preset")?;
        let elf = firmware_sim::qemu::build_link_firmware(preset)?;
        let sock = std::env::temp_dir().join(format!(
            "pacoh-qemu-{}-{task}-{}.sock",
            std::process::id(),
            kind.name()
        ));
        let qemu = firmware_sim::hil::spawn_qemu_link(&elf, &sock)?;
        let mut link = Link::new(qemu.stream.try_clone()?, 1);
        link.timeout = std::time::Duration::from_secs(5);
        link.retries = 2;
        Ok(Self {
            link,
            _qemu: qemu,
            exploration_scale,
            integer: None,
        })
    }
}

impl Venue for Qemu {
    fn run(
        &mut self,
        agent: &mut dyn Agent,
        plant: &mut dyn Plant,
        episode_seed: u64,
        progress: &Progress,
    ) -> Result<Episode> {
        let image = episode_image(self.integer.as_ref(), agent.export()?)?;
        let t0 = Instant::now();
        let policy = car_policy(
            &mut self.link,
            image.clone(),
            agent.car_beta(),
            self.exploration_scale,
        )?;
        let max_steps = plant.max_steps() as u32;
        let ep = firmware_sim::hil::rewarded_episode_over_link(
            &mut self.link,
            plant,
            policy,
            episode_seed,
            max_steps,
        )?;
        let steps = &ep.trace.steps;
        progress.episode.inc(steps.len() as u64);
        let transitions = steps
            .iter()
            .enumerate()
            .map(|(i, (obs, action))| Transition {
                obs: obs.clone(),
                action: action.clone(),
                next_obs: steps
                    .get(i + 1)
                    .map_or(ep.last_obs.clone(), |s| s.0.clone()),
            })
            .collect();
        let out = Episode {
            ret: ep.rewards.iter().sum(),
            steps: steps.len(),
            seconds: t0.elapsed().as_secs_f64(),
            transitions,
        };
        if let Some(path) = self.integer.as_mut() {
            path.after_episode(image.as_deref(), &out, progress);
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pacoh_learn::grbal::GrbalModel;
    use pacoh_learn::numerics::net::MlpShape;
    use rand::SeedableRng;

    /// An agent whose car image is a fixed GrBAL image (random θ), as the `grbal` agent exports.
    struct FixedImage(Vec<u8>);

    impl Agent for FixedImage {
        fn prepare(&mut self, _: usize, _: &Progress) -> Result<bool> {
            Ok(false)
        }
        fn begin_episode(&mut self, _: u64, _: u64) -> Result<()> {
            Ok(())
        }
        fn act(&mut self, _: &[f32], _: &dyn Plant, _: usize, _: &mut [f32]) -> Result<()> {
            bail!("the car plans every action")
        }
        fn export(&self) -> Result<Option<Vec<u8>>> {
            Ok(Some(self.0.clone()))
        }
        fn car_beta(&self) -> f32 {
            0.0
        }
        fn refit(&mut self, _: &crate::transition::History) -> bool {
            false
        }
    }

    fn grbal_image(window: usize) -> Vec<u8> {
        let shape = MlpShape {
            input_dim: 8,
            hidden: vec![32, 32],
            output_dim: 6,
            activation: pacoh_core::Activation::Relu,
        };
        let mut params = vec![0.0f32; shape.n_params()];
        shape.glorot_init(&mut rand::rngs::StdRng::seed_from_u64(5), &mut params);
        let norm = pacoh_core::NormStats::from_slices(
            &[0.0, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0, 0.0],
            &[1.0, 1.0, 1.5, 1.0, 0.5, 2.0, 0.6, 0.6],
            &[0.0; 6],
            &[0.05, 0.05, 0.1, 0.2, 0.1, 0.3],
        )
        .unwrap();
        let model = GrbalModel {
            shape,
            norm,
            params,
            inner_lr: 0.05,
            window,
        };
        pacoh_learn::formats::export::grbal_image(&model).unwrap()
    }

    /// The car's venue through a virtual MCU of `arch` planning with `cfg`.
    fn on_virtual_mcu(
        arch: pacoh_core::Arch,
        cfg: IcemConfig,
        integer: Option<IntegerPath>,
    ) -> Firmware {
        let mcu = VirtualMcu::with_arch(
            plant::by_name("car", None).unwrap(),
            erased_flash(),
            Some(arch),
        )
        .with_planner(cfg)
        .unwrap();
        let mut link = Link::new(Loopback::new(mcu), 1);
        link.timeout = std::time::Duration::from_millis(50);
        Firmware {
            link,
            next_seq: 0,
            exploration_scale: 0.5,
            integer,
        }
    }

    #[test]
    fn the_integer_path_gives_the_same_episode_in_process_and_on_the_virtual_mcu() {
        let cfg = pacoh_core::device::presets::DEVICE_PLAN;
        let progress = Progress::new(1);
        let arch = PRESETS[0].arch(pacoh_core::Activation::Relu);
        let image = pacoh_learn::formats::images::random_image(&arch, 3, None).unwrap();
        let mut agent = FixedImage(image);
        let episode = |integer: bool, agent: &mut FixedImage| {
            let mut v = CarPlannerInProcess::new(cfg).unwrap();
            if integer {
                v = v.integer();
            }
            let mut plant = plant::by_name("car", None).unwrap();
            v.run(agent, plant.as_mut(), 5, &progress).unwrap()
        };
        let a = episode(true, &mut agent);
        let mut fw = on_virtual_mcu(arch, cfg, Some(IntegerPath::default()));
        let mut plant = plant::by_name("car", None).unwrap();
        let b = fw.run(&mut agent, plant.as_mut(), 5, &progress).unwrap();
        assert!(a.steps > 10, "{} steps", a.steps);
        assert_eq!((a.ret, a.steps), (b.ret, b.steps));
        // The car ran the image's integer copy (version 4); the f32 image is not changed.
        let img = agent.0.clone();
        let ran = episode_image(Some(&IntegerPath::default()), Some(img.clone()))
            .unwrap()
            .unwrap();
        assert_eq!(pacoh_core::ModelImage::parse(&ran).unwrap().version(), 4);
        assert_eq!(episode_image(None, Some(img.clone())).unwrap(), Some(img));
        // The calibration keeps the inputs of the episodes run.
        let mut path = IntegerPath::default();
        path.after_episode(None, &a, &progress);
        assert_eq!(path.inputs.len(), a.transitions.len());
        assert_eq!(path.inputs[0].len(), 8);
    }

    #[test]
    fn a_grbal_image_gives_the_same_episode_in_process_and_on_the_virtual_mcu() {
        let cfg = pacoh_core::device::presets::DEVICE_PLAN;
        let progress = Progress::new(1);
        let arch = PRESETS[0].arch(pacoh_core::Activation::Relu);
        let mut agent = FixedImage(grbal_image(8));
        let mut inproc = CarPlannerInProcess::new(cfg).unwrap();
        let mut plant = plant::by_name("car", None).unwrap();
        let a = inproc
            .run(&mut agent, plant.as_mut(), 7, &progress)
            .unwrap();
        let mut fw = on_virtual_mcu(arch, cfg, None);
        let mut plant = plant::by_name("car", None).unwrap();
        let b = fw.run(&mut agent, plant.as_mut(), 7, &progress).unwrap();
        assert!(a.steps > 10, "{} steps", a.steps);
        assert_eq!((a.ret, a.steps), (b.ret, b.steps));
        assert_eq!(a.transitions.len(), b.transitions.len());
        for (x, y) in a.transitions.iter().zip(&b.transitions) {
            assert_eq!(
                (&x.obs, &x.action, &x.next_obs),
                (&y.obs, &y.action, &y.next_obs)
            );
        }
        // The adaptation is part of what ran: the same θ with a 20 times larger step drives differently.
        let mut other = FixedImage({
            let mut m = grbal_image(8);
            let img = pacoh_core::ModelImage::parse(&m).unwrap();
            assert_eq!(img.grbal().unwrap().window, 8);
            m = {
                let spec = img.grbal().unwrap();
                let w: Vec<f32> = img.ensemble_weights().iter().collect();
                let c = pacoh_core::ImageContents {
                    arch: img.arch(),
                    norm: img.norm(),
                    weights: &w,
                    aleatoric_std: None,
                    actor: None,
                    grbal: Some(pacoh_core::image::format::GrbalSpec {
                        inner_lr: spec.inner_lr * 20.0,
                        ..spec
                    }),
                    quant: None,
                    target: None,
                };
                pacoh_learn::formats::export::encode(&c).unwrap()
            };
            m
        });
        let mut plant = plant::by_name("car", None).unwrap();
        let c = inproc
            .run(&mut other, plant.as_mut(), 7, &progress)
            .unwrap();
        let actions = |e: &Episode| {
            e.transitions
                .iter()
                .map(|t| t.action.clone())
                .collect::<Vec<_>>()
        };
        assert_ne!(actions(&a), actions(&c));
    }
}
