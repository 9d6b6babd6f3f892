//! Hardware in the loop: the plant runs here, the controller step runs on the car — the Cortex-M firmware
//! under QEMU, its UART0 on a Unix socket — and every control period is one `ControlStep` exchange over the
//! serial protocol. [`episode_over_link`] runs one episode that way, mirroring [`VirtualMcu::tick`] step for
//! step, so that the same episode on the virtual MCU must give the same observations and actions, bit for
//! bit (the firmware logic is the same code, and `f32` arithmetic with `libm` is the same on both targets).

use std::io::{Read, Write};
use std::os::unix::net::UnixStream;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use pacoh_core::control::ObsVec;
use pacoh_core::link::client::Link;
use pacoh_core::link::protocol::{PolicyKind, Request, Response};

use crate::plant::Plant;
use crate::vmcu::{VirtualMcu, erased_flash, plant_seed};

/// One episode: the observation and action of every control step, and the plant's state after it.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Trace {
    /// (observation, action) per step.
    pub steps: Vec<(Vec<f32>, Vec<f32>)>,
    /// The plant's internal state after each step.
    pub states: Vec<Vec<f64>>,
}

/// Runs one episode with the controller step on the far end of `link`.
pub fn episode_over_link<S: Read + Write>(
    link: &mut Link<S>,
    plant: &mut dyn Plant,
    policy: PolicyKind,
    seed: u64,
    max_steps: u32,
) -> Result<Trace> {
    Ok(rewarded_episode_over_link(link, plant, policy, seed, max_steps)?.trace)
}

/// One episode over a link as a learner sees it: the trace, the reward of every step, and the last
/// observation (the one after the last action).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LinkEpisode {
    /// Observations, actions and states.
    pub trace: Trace,
    /// The reward of each step.
    pub rewards: Vec<f64>,
    /// The observation after the last action.
    pub last_obs: Vec<f32>,
}

/// [`episode_over_link`], with the reward of every step and the last observation.
pub fn rewarded_episode_over_link<S: Read + Write>(
    link: &mut Link<S>,
    plant: &mut dyn Plant,
    policy: PolicyKind,
    seed: u64,
    max_steps: u32,
) -> Result<LinkEpisode> {
    plant.reset(plant_seed(seed));
    match link.request(&Request::StartEpisode {
        policy,
        seed,
        max_steps,
    })? {
        Response::Ack => {}
        r => bail!("the car did not start the episode: {r:?}"),
    }
    let mut trace = Trace::default();
    let mut rewards = Vec::new();
    let mut done = false;
    loop {
        let obs: Vec<f32> = plant.observe_noisy().iter().map(|&v| v as f32).collect();
        let req = Request::ControlStep {
            obs: ObsVec::from_slice(&obs).map_err(|_| anyhow::anyhow!("observation too long"))?,
            last: done,
        };
        match link.request(&req)? {
            Response::Action(a) => {
                let act: Vec<f64> = a.iter().map(|&v| f64::from(v)).collect();
                let st = plant.step(&act);
                done |= st.done;
                trace.steps.push((obs, a.to_vec()));
                trace.states.push(plant.state().to_vec());
                rewards.push(st.reward);
            }
            Response::Ack => {
                return Ok(LinkEpisode {
                    trace,
                    rewards,
                    last_obs: obs,
                });
            }
            r => bail!("unexpected answer to a control step: {r:?}"),
        }
    }
}

/// The same episode on the in-process virtual MCU.
pub fn episode_on_vmcu(
    plant: Box<dyn Plant>,
    policy: PolicyKind,
    seed: u64,
    max_steps: u32,
) -> Result<Trace> {
    crate::vmcu::check_fits(plant.as_ref())?;
    let mut mcu = VirtualMcu::new(plant, erased_flash());
    mcu.trace = Some(Vec::new());
    mcu.start_episode(policy, seed, max_steps)
        .map_err(|r| anyhow::anyhow!("{r}"))?;
    let mut states = Vec::new();
    while mcu.running() {
        mcu.tick();
        if mcu.trace.as_ref().is_some_and(|t| t.len() > states.len()) {
            states.push(mcu.plant().state().to_vec());
        }
    }
    Ok(Trace {
        steps: mcu.trace.take().unwrap_or_default(),
        states,
    })
}

/// QEMU running the serial-link firmware, its UART0 on a Unix socket.
pub struct QemuLink {
    child: Child,
    /// The connected socket.
    pub stream: UnixStream,
    /// The latest `STACK` line the firmware printed on semihosting stdout.
    stack: std::sync::Arc<std::sync::Mutex<Option<crate::qemu::StackMark>>>,
}

impl QemuLink {
    /// The firmware's stack high-water mark so far (it reports one whenever the mark rises after an
    /// answered frame); `None` before the first frame.
    pub fn stack(&self) -> Option<crate::qemu::StackMark> {
        self.stack.lock().ok().and_then(|m| *m)
    }
}

impl Drop for QemuLink {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Boots `elf` (the Cortex-M4F build with feature `serial-link`) under QEMU with UART0 on the socket
/// `sock`, and connects.
pub fn spawn_qemu_link(elf: &Path, sock: &Path) -> Result<QemuLink> {
    spawn_qemu_link_on(pacoh_core::device::presets::McuTarget::CortexM4F, elf, sock)
}

/// [`spawn_qemu_link`] for a build of `target`, on its QEMU machine.
pub fn spawn_qemu_link_on(
    target: pacoh_core::device::presets::McuTarget,
    elf: &Path,
    sock: &Path,
) -> Result<QemuLink> {
    let _ = std::fs::remove_file(sock);
    let child = Command::new("qemu-system-arm")
        .args(crate::qemu::machine(target))
        .args(["-nographic", "-monitor", "none"])
        .args(["-semihosting-config", "enable=on,target=native"])
        .arg("-serial")
        .arg(format!("unix:{},server=on,wait=off", sock.display()))
        .arg("-kernel")
        .arg(elf)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .context("cannot start qemu-system-arm (install it: apt-get install qemu-system-arm)")?;
    let mut child = child;
    let stack = std::sync::Arc::new(std::sync::Mutex::new(None));
    if let Some(out) = child.stdout.take() {
        let mark = std::sync::Arc::clone(&stack);
        // Ends when QEMU does (the pipe closes).
        std::thread::spawn(move || {
            use std::io::BufRead;
            for line in std::io::BufReader::new(out).lines().map_while(Result::ok) {
                if let (Some(m), Ok(mut slot)) = (crate::qemu::StackMark::parse(&line), mark.lock())
                {
                    *slot = Some(m);
                }
            }
        });
    }
    let mut q = QemuLink {
        child,
        stream: UnixStream::pair()?.0,
        stack,
    };
    let t0 = Instant::now();
    loop {
        match UnixStream::connect(sock) {
            Ok(s) => {
                s.set_read_timeout(Some(Duration::from_millis(20)))?;
                q.stream = s;
                return Ok(q);
            }
            Err(_) if t0.elapsed() < Duration::from_secs(10) => {
                if let Some(st) = q.child.try_wait()? {
                    bail!("qemu-system-arm exited early ({st})");
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            Err(e) => return Err(e).context("cannot connect to QEMU's UART socket"),
        }
    }
}
