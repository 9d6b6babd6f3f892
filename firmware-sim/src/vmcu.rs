//! The virtual microcontroller: `pacoh-core`'s [`Device`] (controller step, transition log, A/B slots,
//! protocol) wired to a simulated [`Plant`] instead of the car's sensors and motors.
//!
//! Each control period ([`VirtualMcu::tick`]) the plant's noisy observation goes into
//! [`Device::control_step`], and the action that comes out drives the plant for one period. Time is
//! simulated: an episode takes as long as its arithmetic, unless the server paces it to the plant's rate.
//! When the plant ends an episode (goal, out of bounds) the next observation is handed over as the last one,
//! so the log ends with a `done` record exactly as on the car.
//!
//! Flash is emulated NOR flash ([`RamFlash`], [`SLOT_LEN`] bytes per slot); [`VirtualMcu::power_cycle`]
//! reboots keeping only the flash, as a real power loss does.
//!
//! [`Loopback`] makes a virtual MCU a byte stream, so the host's [`pacoh_core::link::client::Link`] talks to it in
//! process exactly as it talks to a socket or a serial port (used by `firmware-sim collect` and the tests).

use std::collections::VecDeque;
use std::io::{Read, Write};

use pacoh_core::device::firmware::{Device, DeviceConfig};
use pacoh_core::device::flash::RamFlash;
use pacoh_core::device::presets::CarPlanner;
use pacoh_core::link::protocol::{FrameReader, PolicyKind, Request, decode_frame};
use pacoh_core::{Activation, Arch, Target};

use crate::plant::Plant;

/// Bytes per flash slot (image + trailer): the car's 256 KiB model slot.
pub const SLOT_LEN: usize = 256 * 1024;
/// Transitions the log holds (≈ 10 car episodes of 200 steps).
pub const LOG_CAPACITY: usize = 2048;

/// The emulated flash.
pub type SimFlash = RamFlash<Box<[u8]>>;
/// The car's firmware state as the virtual MCU runs it.
pub type SimDevice = Device<SimFlash, LOG_CAPACITY>;

/// Erased flash of [`SLOT_LEN`] bytes per slot.
pub fn erased_flash() -> SimFlash {
    let slot = || vec![0u8; SLOT_LEN].into_boxed_slice();
    RamFlash::new(slot(), slot()).unwrap_or_else(|| unreachable!("equal slot lengths"))
}

/// What one episode did, as the simulator saw it (the car itself does not know its reward).
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeSummary {
    /// The car's episode counter.
    pub episode: u32,
    /// Seed of the episode (plant reset and policy).
    pub seed: u64,
    /// Control steps taken.
    pub steps: u32,
    /// Sum of the plant's rewards.
    pub episode_return: f64,
    /// The plant ended it (goal or out of bounds) rather than the step limit or a stop.
    pub terminated: bool,
}

/// A plant driven by the car's firmware logic.
pub struct VirtualMcu {
    device: Box<SimDevice>,
    plant: Box<dyn Plant>,
    reader: FrameReader,
    plant_done: bool,
    current: Option<EpisodeSummary>,
    /// Every finished episode, in order.
    pub episodes: Vec<EpisodeSummary>,
    /// When set, every control step's (observation, action) is appended here.
    pub trace: Option<Vec<(Vec<f32>, Vec<f32>)>>,
    planner: Option<CarPlanner<Vec<f32>>>,
}

/// The architecture the serial-link firmware is built for: the 2×32 car ensemble, ReLU, delta-state.
pub fn serial_firmware_arch() -> Arch {
    pacoh_core::device::presets::Car2x32::arch(Activation::Relu, Target::Delta)
}

/// The plant's reset seed for an episode seed (the policy uses the seed itself).
pub fn plant_seed(seed: u64) -> u64 {
    seed ^ 0xA076_1D64_78BD_642F
}

/// Whether `plant` fits the car's controller: at most [`pacoh_core::control::MAX_OBS`] observation and
/// [`pacoh_core::control::MAX_ACTION`] action components (the MuJoCo plants do not); the error says which.
pub fn check_fits(plant: &dyn Plant) -> anyhow::Result<()> {
    use pacoh_core::control::{MAX_ACTION, MAX_OBS};
    if plant.obs_dim() > MAX_OBS || plant.action_dim() > MAX_ACTION {
        anyhow::bail!(
            "{} has {} observation and {} action components; the car's controller (and so the virtual MCU) \
             holds at most {MAX_OBS} and {MAX_ACTION}",
            plant.name(),
            plant.obs_dim(),
            plant.action_dim()
        );
    }
    Ok(())
}

impl VirtualMcu {
    /// Boots a virtual MCU for `plant` over `flash` as the firmware is built: the car accepts the serial-link
    /// firmware's architecture only (car-2x32, ReLU, delta-state: [`serial_firmware_arch`]); another plant,
    /// for which no firmware is built, any valid image of its dimensions.
    pub fn new(plant: Box<dyn Plant>, flash: SimFlash) -> Self {
        let car = plant.obs_dim() == pacoh_core::device::presets::CAR_STATE_DIM
            && plant.action_dim() == pacoh_core::device::presets::CAR_ACTION_DIM;
        let arch = car.then(serial_firmware_arch);
        Self::with_arch(plant, flash, arch)
    }

    /// Boots a virtual MCU whose firmware is built for `expected` (`None`: any valid image of the plant's
    /// dimensions), which refuses every other image as the firmware does.
    pub fn with_arch(plant: Box<dyn Plant>, flash: SimFlash, expected: Option<Arch>) -> Self {
        let cfg = DeviceConfig {
            obs_dim: plant.obs_dim(),
            action_dim: plant.action_dim(),
            expected_arch: expected,
            control_period_us: (plant.dt() * 1e6).round() as u32,
            // `with_planner` reserves the adaptation memory of a whole log ring
            grbal_window: LOG_CAPACITY,
            target: None,
        };
        Self {
            device: Box::new(Device::boot(flash, cfg)),
            plant,
            reader: FrameReader::new(),
            plant_done: false,
            current: None,
            episodes: Vec::new(),
            trace: None,
            planner: None,
        }
    }

    /// Gives the car the planner of [`PolicyKind::Model`] episodes (iCEM with `cfg` on the flashed image;
    /// the car's presets only).
    pub fn with_planner(
        mut self,
        cfg: pacoh_core::control::icem::IcemConfig,
    ) -> anyhow::Result<Self> {
        use pacoh_core::device::presets::{CAR_ACTION_DIM, CAR_PLAN_DIM, CAR_STATE_DIM};
        if self.plant.obs_dim() != CAR_STATE_DIM || self.plant.action_dim() != CAR_ACTION_DIM {
            anyhow::bail!("on-board planning needs the car's dimensions (the firmware presets)");
        }
        cfg.check(CAR_PLAN_DIM)
            .map_err(|e| anyhow::anyhow!("planner: {e}"))?;
        let storage =
            vec![
                0.0f32;
                pacoh_core::control::icem::Icem::<Vec<f32>>::storage_len(&cfg, CAR_PLAN_DIM)
            ];
        // GrBAL images adapt on up to a whole log ring of transitions, for either car width.
        let grbal = vec![0.0f32; pacoh_core::device::grbal::grbal_storage_len(64, LOG_CAPACITY)];
        self.planner = Some(
            CarPlanner::new(cfg, storage, 0)
                .map_err(|e| anyhow::anyhow!("planner: {e}"))?
                .with_grbal(grbal),
        );
        Ok(self)
    }

    /// The firmware state.
    pub fn device(&self) -> &SimDevice {
        &self.device
    }

    /// Mutable firmware state (fault injection).
    pub fn device_mut(&mut self) -> &mut SimDevice {
        &mut self.device
    }

    /// The plant.
    pub fn plant(&self) -> &dyn Plant {
        self.plant.as_ref()
    }

    /// Power off and on: RAM (log, transfer, episode) is lost, the flash stays, boot selection runs again.
    pub fn power_cycle(&mut self) {
        let cfg = self.device.config().clone();
        let flash = std::mem::replace(&mut *self.device, Device::boot(erased_flash(), cfg.clone()))
            .into_flash();
        *self.device = Device::boot(flash, cfg);
        self.reader = FrameReader::new();
        self.plant_done = false;
        self.current = None;
    }

    /// Feeds bytes received on the serial line; appends the answers' bytes to `out`.
    pub fn receive(&mut self, bytes: &[u8], out: &mut Vec<u8>) {
        for &b in bytes {
            let Some(frame) = self.reader.push(b) else {
                continue;
            };
            let start_seed = match &frame {
                Ok(plain) => match decode_frame::<Request<'_>>(plain) {
                    Ok((_, Request::StartEpisode { seed, .. })) => Some(seed),
                    _ => None,
                },
                Err(_) => None,
            };
            let was_running = self.device.running();
            let before = self.device.status().episode;
            let answer = match self.planner.as_mut() {
                Some(p) => self.device.on_frame_with(frame, p),
                None => self.device.on_frame(frame),
            };
            out.extend_from_slice(answer);
            let started = !was_running
                && self.device.running()
                && (self.device.status().episode != before || self.current.is_none());
            if let (true, Some(seed)) = (started, start_seed) {
                self.begin(seed);
            }
        }
    }

    fn begin(&mut self, seed: u64) {
        self.plant.reset(plant_seed(seed));
        self.plant_done = false;
        self.current = Some(EpisodeSummary {
            episode: self.device.status().episode,
            seed,
            steps: 0,
            episode_return: 0.0,
            terminated: false,
        });
    }

    /// Starts an episode directly (as the car's own button would), bypassing the serial link.
    pub fn start_episode(
        &mut self,
        policy: PolicyKind,
        seed: u64,
        max_steps: u32,
    ) -> Result<(), pacoh_core::link::protocol::Refusal> {
        match self.planner.as_mut() {
            Some(p) => self.device.start_episode_with(policy, seed, max_steps, p)?,
            None => self.device.start_episode(policy, seed, max_steps)?,
        }
        self.begin(seed);
        Ok(())
    }

    /// An episode is running.
    pub fn running(&self) -> bool {
        self.device.running()
    }

    /// One control period, if an episode runs; returns whether one ran.
    pub fn tick(&mut self) -> bool {
        if !self.device.running() {
            if let Some(done) = self.current.take() {
                // Stopped from the host.
                self.episodes.push(done);
            }
            return false;
        }
        let obs: Vec<f32> = self
            .plant
            .observe_noisy()
            .iter()
            .map(|&v| v as f32)
            .collect();
        let stepped = match self.planner.as_mut() {
            Some(p) => self.device.control_step_with(&obs, self.plant_done, p),
            None => self.device.control_step(&obs, self.plant_done),
        };
        match stepped {
            Ok(Some(action)) => {
                if let Some(t) = self.trace.as_mut() {
                    t.push((obs.clone(), action.to_vec()));
                }
                let a: Vec<f64> = action.iter().map(|&v| f64::from(v)).collect();
                let step = self.plant.step(&a);
                if let Some(cur) = self.current.as_mut() {
                    cur.steps += 1;
                    cur.episode_return += step.reward;
                    cur.terminated |= step.done && cur.steps < self.plant.max_steps() as u32;
                }
                self.plant_done |= step.done;
            }
            Ok(None) | Err(_) => {
                // Err: an observation the car refuses (non-finite): the episode ends here.
                if self.device.running() {
                    let _ = self.device.stop_episode();
                }
                self.plant_done = false;
                if let Some(done) = self.current.take() {
                    self.episodes.push(done);
                }
            }
        }
        true
    }

    /// Runs the current episode to its end.
    pub fn finish_episode(&mut self) {
        while self.tick() {}
        self.tick();
    }
}

/// A virtual MCU as an in-process byte stream: what is written is received by the MCU, what the MCU answers
/// is read back. Episodes started over the stream run to their end before the answer is read (simulated
/// time costs nothing).
pub struct Loopback {
    /// The MCU.
    pub mcu: VirtualMcu,
    pending: VecDeque<u8>,
    /// Fault injection: bytes of the MCU's answers to corrupt, as `(index of the byte among all answer
    /// bytes so far, xor mask)`.
    pub corrupt: Vec<(usize, u8)>,
    /// Fault injection: writes (requests) lost on the way to the MCU, by index among all writes.
    pub lose_writes: Vec<usize>,
    /// Fault injection: answer bytes sent twice, by index among all answer bytes.
    pub duplicate: Vec<usize>,
    /// Fault injection: reads that find nothing although answers are pending (a slow link), by index
    /// among all reads.
    pub delay_reads: Vec<usize>,
    /// Fault injection: the link is cut for good after this many writes (later writes and reads fail).
    pub cut_after_writes: Option<usize>,
    sent: usize,
    writes: usize,
    reads: usize,
}

impl Loopback {
    /// Wraps `mcu`.
    pub fn new(mcu: VirtualMcu) -> Self {
        Self {
            mcu,
            pending: VecDeque::new(),
            corrupt: Vec::new(),
            lose_writes: Vec::new(),
            duplicate: Vec::new(),
            delay_reads: Vec::new(),
            cut_after_writes: None,
            sent: 0,
            writes: 0,
            reads: 0,
        }
    }
}

impl Loopback {
    /// Counts bytes, writes and reads from here on, for the fault indices set after this call.
    pub fn restart_counts(&mut self) {
        (self.sent, self.writes, self.reads) = (0, 0, 0);
    }
}

impl Write for Loopback {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        if self.cut_after_writes.is_some_and(|n| self.writes >= n) {
            return Err(std::io::ErrorKind::BrokenPipe.into());
        }
        self.writes += 1;
        if self.lose_writes.contains(&(self.writes - 1)) {
            return Ok(buf.len());
        }
        let mut out = Vec::new();
        self.mcu.receive(buf, &mut out);
        while self.mcu.running() {
            self.mcu.finish_episode();
        }
        for b in out {
            let mask = self
                .corrupt
                .iter()
                .filter(|(i, _)| *i == self.sent)
                .fold(0u8, |m, (_, x)| m | x);
            self.pending.push_back(b ^ mask);
            if self.duplicate.contains(&self.sent) {
                self.pending.push_back(b ^ mask);
            }
            self.sent += 1;
        }
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Read for Loopback {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        if self.cut_after_writes.is_some_and(|n| self.writes >= n) && self.pending.is_empty() {
            return Err(std::io::ErrorKind::BrokenPipe.into());
        }
        self.reads += 1;
        if self.pending.is_empty() || self.delay_reads.contains(&(self.reads - 1)) {
            return Err(std::io::Error::new(
                std::io::ErrorKind::WouldBlock,
                "no answer pending",
            ));
        }
        let n = buf.len().min(self.pending.len());
        for (d, s) in buf.iter_mut().zip(self.pending.drain(..n)) {
            *d = s;
        }
        Ok(n)
    }
}
