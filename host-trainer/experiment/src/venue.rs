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
    if e.via_qemu {
        return Ok(Box::new(Qemu::boot(task, kind, e.exploration_scale)?));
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
        }));
    }
    Ok(Box::new(CarPlannerInProcess::new(cfg.planner)?))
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
/// the agent acts itself only while it has no model (exploration).
pub struct CarPlannerInProcess {
    planner: CarPlanner<Vec<f32>>,
}

impl CarPlannerInProcess {
    /// The car's planner configured by `cfg`.
    pub fn new(cfg: IcemConfig) -> Result<Self> {
        cfg.check(CAR_PLAN_DIM)
            .map_err(|err| anyhow::anyhow!("planner: {err}"))?;
        let storage = vec![0.0f32; Icem::<Vec<f32>>::storage_len(&cfg, CAR_PLAN_DIM)];
        let planner =
            CarPlanner::new(cfg, storage, 0).map_err(|err| anyhow::anyhow!("planner: {err}"))?;
        Ok(Self { planner })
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
        let image = agent.export()?;
        agent.begin_episode(episode_seed, Seeds::reset(episode_seed, true))?;
        pacoh_core::device::firmware::ModelPolicy::reset(&mut self.planner, episode_seed);
        let parsed = image
            .as_deref()
            .map(pacoh_core::ModelImage::parse)
            .transpose()?;
        let beta = agent.car_beta();
        let planner = &mut self.planner;
        in_process(
            plant,
            episode_seed,
            true,
            progress,
            |obs, p, t, act| match &parsed {
                Some(img) => {
                    // The firmware holds still when it cannot plan, and so does this copy of it.
                    if !pacoh_core::device::firmware::ModelPolicy::act(planner, img, obs, beta, act)
                    {
                        act.iter_mut().for_each(|v| *v = 0.0);
                    }
                    act.iter_mut().for_each(|v| *v = v.clamp(-1.0, 1.0));
                    Ok(())
                }
                None => agent.act(obs, p, t, act),
            },
        )
    }
}

/// Through the virtual MCU over the serial protocol: the agent's image flashed, the episode planned (or
/// acted by the actor) on the car, the log pulled back.
pub struct Firmware {
    link: Link<Loopback>,
    next_seq: u32,
    exploration_scale: f32,
}

impl Venue for Firmware {
    fn run(
        &mut self,
        agent: &mut dyn Agent,
        plant: &mut dyn Plant,
        episode_seed: u64,
        _progress: &Progress,
    ) -> Result<Episode> {
        let image = agent.export()?;
        let t0 = Instant::now();
        let l = &mut self.link;
        let policy = car_policy(l, image, agent.car_beta(), self.exploration_scale)?;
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
        Ok(Episode {
            ret: summary.episode_return,
            steps: summary.steps as usize,
            seconds: t0.elapsed().as_secs_f64(),
            transitions,
        })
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
        let image = agent.export()?;
        let t0 = Instant::now();
        let policy = car_policy(
            &mut self.link,
            image,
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
        Ok(Episode {
            ret: ep.rewards.iter().sum(),
            steps: steps.len(),
            seconds: t0.elapsed().as_secs_f64(),
            transitions,
        })
    }
}
