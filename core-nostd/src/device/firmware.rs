//! The car's firmware logic, board-independent: the controller step, the transition log, the A/B model slots
//! and the serial protocol's car side. The virtual MCU of `firmware-sim` and the Cortex-M firmware both run
//! this one [`Device`]; only the byte stream, the flash and the clock differ.
//!
//! The controller step ([`Device::control_step`]) takes the observation of the current control period and
//! returns the action to apply; it logs the transition that the observation completes (previous observation,
//! previous action, this observation). An episode ends when the plant side says so (`last`: goal reached, out
//! of bounds, its own step limit) or after the episode's `max_steps` actions; the final observation is logged
//! as the `next_obs` of a record with `done` set.
//!
//! Requests are answered by [`Device::on_frame`]: a frame identical to the previous one (same sequence number,
//! same bytes — the host resending after a lost answer) gets the previous answer again and is not acted upon
//! twice. Every request is checked before anything changes; a refused request changes nothing.
//!
//! ```
//! use pacoh_core::device::firmware::{Device, DeviceConfig};
//! use pacoh_core::device::flash::RamFlash;
//! use pacoh_core::link::protocol::PolicyKind;
//! let cfg = DeviceConfig {
//!     obs_dim: 2, action_dim: 1, expected_arch: None, control_period_us: 50_000, grbal_window: 0, target: None,
//! };
//! let mut car = Device::<RamFlash<[u8; 4096]>, 64>::boot(RamFlash::erased(), cfg);
//! car.start_episode(PolicyKind::Zero, 1, 3).unwrap();
//! let mut steps = 0;
//! while let Ok(Some(a)) = car.control_step(&[0.0, steps as f32], false) {
//!     assert_eq!(a.as_slice(), &[0.0]);
//!     steps += 1;
//! }
//! assert_eq!(steps, 3); // three actions, then the fourth observation ends the episode
//! assert_eq!(car.log().len(), 3);
//! ```

use crate::control::noise::colored_noise;
use crate::control::rng::SplitMix64;
use crate::device::flash::{self, Flash, Slot, Trailer};
use crate::image::format::{IMAGE_CRC, ModelImage};
use crate::link::protocol::{
    self, FrameError, LogBatch, MAX_CHUNK, MAX_FRAME, MAX_LOG_BATCH, MAX_WIRE, PolicyKind, Refusal,
    Request, Response, SlotStatus, Status,
};
use crate::model::arch::Arch;
use crate::{
    control::{ActionVec, MAX_ACTION, MAX_OBS, ObsVec},
    link::log::{LogRing, Recent, Transition},
};

/// Acts on a model image: what [`PolicyKind::Model`] episodes run ([`crate::device::presets::CarPlanner`] for the car:
/// the image's SAC actor when it carries one, iCEM on its ensemble otherwise).
pub trait ModelPolicy {
    /// Whether this policy can plan with `image`.
    fn accepts(&self, image: &ModelImage<'_>) -> bool;
    /// A new episode starts, with randomness from `seed` (forget the warm start).
    fn reset(&mut self, seed: u64);
    /// Writes the action for `obs` planned on `image` with optimism `beta` into `out`; `false` if it cannot.
    /// `recent` holds the transitions of the running episode so far, oldest first (what the ring still
    /// holds of them), which a GrBAL image adapts on.
    fn act(
        &mut self,
        image: &ModelImage<'_>,
        obs: &[f32],
        beta: f32,
        recent: Recent<'_>,
        out: &mut [f32],
    ) -> bool;
}

/// No planning: [`PolicyKind::Model`] episodes are refused.
#[derive(Clone, Copy, Debug, Default)]
pub struct NoModel;

impl ModelPolicy for NoModel {
    fn accepts(&self, _: &ModelImage<'_>) -> bool {
        false
    }
    fn reset(&mut self, _: u64) {}
    fn act(&mut self, _: &ModelImage<'_>, _: &[f32], _: f32, _: Recent<'_>, _: &mut [f32]) -> bool {
        false
    }
}

/// The code of [`Refusal::ImageRejected`] for a GrBAL image whose adaptation window is larger than the
/// car's log ring or than its adaptation memory ([`DeviceConfig::grbal_window`]).
pub const GRBAL_WINDOW_CODE: &str = "grbal-window-exceeds-log";

/// The code of [`Refusal::ImageRejected`] for an image meant for another microcontroller target (its
/// planning preset is not this build's).
pub const TARGET_CODE: &str = "target-mismatch";

/// Longest block of exploration noise: an episode draws one block as long as itself, longer episodes a fresh
/// block every this many steps.
pub const NOISE_BLOCK: usize = 256;

/// What the car is: its plant's dimensions and the model architecture it accepts.
#[derive(Clone, Debug, PartialEq)]
pub struct DeviceConfig {
    /// Observation dimension (≤ [`MAX_OBS`]).
    pub obs_dim: usize,
    /// Action dimension (≤ [`MAX_ACTION`]).
    pub action_dim: usize,
    /// The architecture a model image must have (`None`: any valid image).
    pub expected_arch: Option<Arch>,
    /// Control period in microseconds (reported in the status, stored in pulled logs).
    pub control_period_us: u32,
    /// The longest GrBAL adaptation window the build has memory for (0: no GrBAL image); a GrBAL image
    /// with a longer window, or one longer than the log ring, is refused at the commit
    /// ([`GRBAL_WINDOW_CODE`]).
    pub grbal_window: usize,
    /// The code of the microcontroller target this build is (`crate::device::presets::McuTarget::code`;
    /// `None`: any): an image that names another target ([`ModelImage::target`]) is refused
    /// ([`TARGET_CODE`]).
    pub target: Option<u32>,
}

impl DeviceConfig {
    /// Why this car refuses the valid image `img` with a log ring of `log` records — the code of
    /// [`Refusal::ImageRejected`] — or `None` when it takes it: whatever the build accepts, a model must map the
    /// car's observation and action to its observation (`arch-mismatch`), a GrBAL image's window must fit
    /// the log ring and the adaptation memory ([`GRBAL_WINDOW_CODE`]), and an image that names a target
    /// must name this build's ([`TARGET_CODE`]). A flash commit and the boot selection
    /// both ask.
    pub fn refusal(&self, img: &ModelImage<'_>, log: usize) -> Option<&'static str> {
        let arch = img.arch();
        if usize::from(arch.input_dim) != self.obs_dim + self.action_dim
            || usize::from(arch.output_dim) != self.obs_dim
        {
            return Some("arch-mismatch");
        }
        if img
            .grbal()
            .is_some_and(|g| g.window as usize > log.min(self.grbal_window))
        {
            return Some(GRBAL_WINDOW_CODE);
        }
        if let (Some(mine), Some(theirs)) = (self.target, img.target())
            && mine != theirs
        {
            return Some(TARGET_CODE);
        }
        None
    }
}

#[derive(Clone, Debug)]
struct FlashSession {
    slot: Slot,
    len: u32,
    crc: u32,
    written: u32,
}

#[derive(Clone, Debug)]
struct Episode {
    running: bool,
    /// Episodes started since boot.
    started: u32,
    step: u32,
    max_steps: u32,
    policy: PolicyKind,
    rng: SplitMix64,
    noise: [[f32; NOISE_BLOCK]; MAX_ACTION],
    prev: Option<(ObsVec, ActionVec)>,
}

/// The car's firmware state over a flash `F` and a log of `LOG` records.
#[derive(Clone, Debug)]
pub struct Device<F: Flash, const LOG: usize> {
    cfg: DeviceConfig,
    flash: F,
    active: Option<Slot>,
    slots: [SlotStatus; 2],
    log: LogRing<LOG>,
    flashing: Option<FlashSession>,
    episode: Episode,
    last: Option<(u32, u32)>,
    last_wire: [u8; MAX_WIRE],
    last_len: usize,
    bad_wire: [u8; 32],
    scratch: [u8; MAX_FRAME],
}

impl<F: Flash, const LOG: usize> Device<F, LOG> {
    /// Powers up: boot selection over the slots (the newest valid image becomes active), an empty log.
    /// Dimensions above [`MAX_OBS`]/[`MAX_ACTION`] are clamped.
    pub fn boot(flash: F, mut cfg: DeviceConfig) -> Self {
        cfg.obs_dim = cfg.obs_dim.min(MAX_OBS);
        cfg.action_dim = cfg.action_dim.min(MAX_ACTION);
        let (active, slots) = flash::select_boot(&flash, cfg.expected_arch.as_ref(), &|img| {
            cfg.refusal(img, LOG).is_none()
        });
        Self {
            cfg,
            flash,
            active,
            slots,
            log: LogRing::new(),
            flashing: None,
            episode: Episode {
                running: false,
                started: 0,
                step: 0,
                max_steps: 0,
                policy: PolicyKind::Zero,
                rng: SplitMix64::new(0),
                noise: [[0.0; NOISE_BLOCK]; MAX_ACTION],
                prev: None,
            },
            last: None,
            last_wire: [0; MAX_WIRE],
            last_len: 0,
            bad_wire: [0; 32],
            scratch: [0; MAX_FRAME],
        }
    }

    /// The configuration.
    pub fn config(&self) -> &DeviceConfig {
        &self.cfg
    }

    /// The flash (to power-cycle: take it and [`Device::boot`] again).
    pub fn flash(&self) -> &F {
        &self.flash
    }

    /// Mutable flash (fault injection in tests).
    pub fn flash_mut(&mut self) -> &mut F {
        &mut self.flash
    }

    /// Powers down, keeping only the flash (RAM — the log, a transfer in progress — is lost).
    pub fn into_flash(self) -> F {
        self.flash
    }

    /// The transition log.
    pub fn log(&self) -> &LogRing<LOG> {
        &self.log
    }

    /// The slot that booted.
    pub fn active_slot(&self) -> Option<Slot> {
        self.active
    }

    /// The active model image, if any.
    pub fn active_image(&self) -> Option<ModelImage<'_>> {
        let bytes = flash::image_bytes(&self.flash, self.active?)?;
        ModelImage::parse(bytes).ok()
    }

    /// An episode is running.
    pub fn running(&self) -> bool {
        self.episode.running
    }

    /// The status report.
    pub fn status(&self) -> Status {
        let e = &self.episode;
        Status {
            obs_dim: self.cfg.obs_dim as u8,
            action_dim: self.cfg.action_dim as u8,
            control_period_us: self.cfg.control_period_us,
            running: e.running,
            episode: e.started.saturating_sub(1),
            step: e.step,
            log_oldest: self.log.oldest_seq(),
            log_next: self.log.next_seq(),
            log_dropped: self.log.dropped(),
            log_capacity: LOG as u32,
            active_slot: self.active.map(|s| s.index() as u8),
            slots: self.slots,
            slot_capacity: flash::image_capacity(&self.flash) as u32,
        }
    }

    /// Starts an episode (a [`PolicyKind::Model`] episode is refused: see [`Device::start_episode_with`]).
    pub fn start_episode(
        &mut self,
        policy: PolicyKind,
        seed: u64,
        max_steps: u32,
    ) -> Result<(), Refusal> {
        self.start_episode_with(policy, seed, max_steps, &mut NoModel)
    }

    /// Starts an episode whose [`PolicyKind::Model`] actions `model` plans.
    pub fn start_episode_with(
        &mut self,
        policy: PolicyKind,
        seed: u64,
        max_steps: u32,
        model: &mut dyn ModelPolicy,
    ) -> Result<(), Refusal> {
        if self.episode.running {
            return Err(Refusal::Busy);
        }
        if let PolicyKind::Model { beta } = policy {
            if !(beta.is_finite() && beta >= 0.0) {
                return Err(Refusal::BadRequest);
            }
            if !self.active_image().is_some_and(|img| model.accepts(&img)) {
                return Err(Refusal::NoModel);
            }
            model.reset(seed);
        }
        if let PolicyKind::Random { beta, scale } = policy
            && (beta.is_nan()
                || beta.abs() > crate::control::noise::MAX_BETA
                || !scale.is_finite()
                || scale < 0.0)
        {
            return Err(Refusal::BadRequest);
        }
        let e = &mut self.episode;
        e.running = true;
        e.started = e.started.wrapping_add(1);
        e.step = 0;
        e.max_steps = max_steps;
        e.policy = policy;
        e.rng = SplitMix64::new(seed);
        e.prev = None;
        Ok(())
    }

    /// Ends the running episode now (a half-finished transition — an action without its outcome — is not
    /// logged).
    pub fn stop_episode(&mut self) -> Result<(), Refusal> {
        if !self.episode.running {
            return Err(Refusal::NotRunning);
        }
        self.episode.running = false;
        self.episode.prev = None;
        Ok(())
    }

    /// One control period: logs the transition that `obs` completes and returns the next action, or `None`
    /// when the episode ends with `obs` (`last`, or `max_steps` actions taken).
    pub fn control_step(&mut self, obs: &[f32], last: bool) -> Result<Option<ActionVec>, Refusal> {
        self.control_step_with(obs, last, &mut NoModel)
    }

    /// [`Device::control_step`] with `model` planning the actions of a [`PolicyKind::Model`] episode.
    pub fn control_step_with(
        &mut self,
        obs: &[f32],
        last: bool,
        model: &mut dyn ModelPolicy,
    ) -> Result<Option<ActionVec>, Refusal> {
        if !self.episode.running {
            return Err(Refusal::NotRunning);
        }
        if obs.len() != self.cfg.obs_dim || obs.iter().any(|v| !v.is_finite()) {
            return Err(Refusal::BadRequest);
        }
        let obs_vec = ObsVec::from_slice(obs).map_err(|_| Refusal::BadRequest)?;
        let ends = last || self.episode.step >= self.episode.max_steps;
        let e = &mut self.episode;
        if let Some((prev_obs, prev_act)) = e.prev.take() {
            let t = Transition {
                seq: 0,
                episode: e.started.saturating_sub(1),
                step: e.step.saturating_sub(1),
                obs: prev_obs,
                action: prev_act,
                next_obs: obs_vec.clone(),
                done: ends,
            };
            self.log.push(t);
        }
        if ends {
            e.running = false;
            return Ok(None);
        }
        let action = match e.policy {
            PolicyKind::Model { beta } => {
                let mut a = [0.0f32; MAX_ACTION];
                let dim = self.cfg.action_dim;
                let recent = self.log.episode_tail(e.started.saturating_sub(1));
                let planned = self.active_image().is_some_and(|img| {
                    a.get_mut(..dim)
                        .is_some_and(|out| model.act(&img, obs, beta, recent, out))
                });
                // A model that cannot plan (never after the start check) drives nothing.
                let mut v = ActionVec::new();
                for &x in a.iter().take(dim) {
                    // A non-finite plan (a model that overflowed) drives nothing.
                    let ok = planned && x.is_finite();
                    let _ = v.push(if ok { x.clamp(-1.0, 1.0) } else { 0.0 });
                }
                v
            }
            _ => self.policy_action(),
        };
        let e = &mut self.episode;
        e.prev = Some((obs_vec, action.clone()));
        e.step = e.step.saturating_add(1);
        Ok(Some(action))
    }

    fn policy_action(&mut self) -> ActionVec {
        let e = &mut self.episode;
        let dim = self.cfg.action_dim;
        let t = e.step as usize;
        let mut a = ActionVec::new();
        for i in 0..dim {
            let v = match e.policy {
                PolicyKind::Zero => 0.0,
                PolicyKind::Random { beta, scale } => {
                    let k = t % NOISE_BLOCK;
                    if k == 0 && i == 0 {
                        // A block as long as the rest of the episode (at most NOISE_BLOCK).
                        let left = (e.max_steps as usize)
                            .saturating_sub(t)
                            .clamp(1, NOISE_BLOCK);
                        for row in e.noise.iter_mut().take(dim) {
                            if let Some(block) = row.get_mut(..left) {
                                colored_noise(beta, &mut e.rng, block);
                            }
                        }
                    }
                    scale
                        * e.noise
                            .get(i)
                            .and_then(|r| r.get(k))
                            .copied()
                            .unwrap_or(0.0)
                }
                PolicyKind::Scripted => {
                    let period = 40.0 + 17.0 * i as f32;
                    0.8 * libm::sinf(core::f32::consts::TAU * t as f32 / period + i as f32)
                }
                PolicyKind::Model { .. } => 0.0,
            };
            let _ = a.push(if v.is_finite() {
                v.clamp(-1.0, 1.0)
            } else {
                0.0
            });
        }
        a
    }

    /// Carries out one request (no resend detection: see [`Device::on_frame`]).
    pub fn handle(&mut self, req: &Request<'_>) -> Response {
        self.handle_with(req, &mut NoModel)
    }

    /// [`Device::handle`] with `model` for [`PolicyKind::Model`] episodes.
    pub fn handle_with(&mut self, req: &Request<'_>, model: &mut dyn ModelPolicy) -> Response {
        match self.try_handle(req, model) {
            Ok(r) => r,
            Err(refusal) => Response::Refused(refusal),
        }
    }

    fn try_handle(
        &mut self,
        req: &Request<'_>,
        model: &mut dyn ModelPolicy,
    ) -> Result<Response, Refusal> {
        match req {
            Request::Status => Ok(Response::Status(self.status())),
            Request::StartEpisode {
                policy,
                seed,
                max_steps,
            } => self
                .start_episode_with(*policy, *seed, *max_steps, model)
                .map(|()| Response::Ack),
            Request::StopEpisode => self.stop_episode().map(|()| Response::Ack),
            Request::PullLogs { from_seq, max } => {
                let max = usize::from(*max);
                if max == 0 || max > MAX_LOG_BATCH {
                    return Err(Refusal::BadRequest);
                }
                let mut records = heapless::Vec::new();
                for t in self.log.since(*from_seq).take(max) {
                    let _ = records.push(t.clone());
                }
                Ok(Response::Logs(LogBatch {
                    oldest_seq: self.log.oldest_seq(),
                    next_seq: self.log.next_seq(),
                    dropped: self.log.dropped(),
                    records,
                }))
            }
            Request::ReleaseLogs { upto_seq } => {
                if *upto_seq > self.log.next_seq() {
                    return Err(Refusal::BadRequest);
                }
                // While an episode runs, its GrBAL adaptation reads the last records of the log: the last
                // `grbal_window` stay until the episode ends.
                let upto = if self.episode.running {
                    let keep = LOG.min(self.cfg.grbal_window) as u32;
                    (*upto_seq).min(self.log.next_seq().saturating_sub(keep))
                } else {
                    *upto_seq
                };
                self.log.release(upto);
                Ok(Response::Ack)
            }
            Request::FlashBegin { len, crc } => self.flash_begin(*len, *crc),
            Request::FlashChunk { offset, data } => self.flash_chunk(*offset, data),
            Request::FlashCommit => self.flash_commit(),
            Request::Activate => {
                if self.episode.running {
                    return Err(Refusal::Busy);
                }
                let cfg = &self.cfg;
                let (active, slots) =
                    flash::select_boot(&self.flash, cfg.expected_arch.as_ref(), &|img| {
                        cfg.refusal(img, LOG).is_none()
                    });
                self.active = active;
                self.slots = slots;
                Ok(Response::Ack)
            }
            Request::ControlStep { obs, last } => {
                Ok(match self.control_step_with(obs, *last, model)? {
                    Some(a) => Response::Action(a),
                    None => Response::Ack,
                })
            }
        }
    }

    fn flash_begin(&mut self, len: u32, crc: u32) -> Result<Response, Refusal> {
        if self.episode.running {
            return Err(Refusal::Busy);
        }
        let cap = flash::image_capacity(&self.flash) as u32;
        if len > cap {
            return Err(Refusal::TooLong { max: cap });
        }
        if len == 0 {
            return Err(Refusal::BadRequest);
        }
        // Never the running slot: if power fails from here on, the active image is untouched.
        let slot = self.active.map_or(Slot::A, Slot::other);
        self.flashing = None;
        self.flash.erase(slot).map_err(|_| Refusal::FlashFault)?;
        if let Some(st) = self.slots.get_mut(slot.index()) {
            *st = SlotStatus::default();
        }
        self.flashing = Some(FlashSession {
            slot,
            len,
            crc,
            written: 0,
        });
        Ok(Response::Ack)
    }

    fn flash_chunk(&mut self, offset: u32, data: &[u8]) -> Result<Response, Refusal> {
        if self.episode.running {
            return Err(Refusal::Busy);
        }
        let s = self.flashing.as_mut().ok_or(Refusal::NotFlashing)?;
        if offset != s.written {
            return Err(Refusal::BadOffset {
                expected: s.written,
            });
        }
        if data.is_empty() || data.len() > MAX_CHUNK {
            return Err(Refusal::BadRequest);
        }
        let end = offset.saturating_add(data.len() as u32);
        if end > s.len {
            return Err(Refusal::TooLong { max: s.len });
        }
        let slot = s.slot;
        if self.flash.program(slot, offset as usize, data).is_err() {
            self.flashing = None;
            return Err(Refusal::FlashFault);
        }
        if let Some(s) = self.flashing.as_mut() {
            s.written = end;
        }
        Ok(Response::Ack)
    }

    fn flash_commit(&mut self) -> Result<Response, Refusal> {
        if self.episode.running {
            return Err(Refusal::Busy);
        }
        let s = self.flashing.clone().ok_or(Refusal::NotFlashing)?;
        if s.written != s.len {
            return Err(Refusal::Incomplete { written: s.written });
        }
        let bytes = self
            .flash
            .slot(s.slot)
            .get(..s.len as usize)
            .ok_or(Refusal::FlashFault)?;
        let found = IMAGE_CRC.checksum(bytes);
        if found != s.crc {
            self.flashing = None;
            return Err(Refusal::CrcMismatch {
                expected: s.crc,
                found,
            });
        }
        let parsed = match &self.cfg.expected_arch {
            Some(arch) => ModelImage::parse_for(bytes, arch),
            None => ModelImage::parse(bytes),
        };
        let code = match &parsed {
            Err(e) => Some(e.code()),
            Ok(img) => self.cfg.refusal(img, LOG),
        };
        if let Some(c) = code {
            self.flashing = None;
            let mut code = heapless::String::new();
            let _ = code.push_str(c);
            return Err(Refusal::ImageRejected { code });
        }
        let generation = self
            .slots
            .iter()
            .map(|st| st.generation)
            .max()
            .unwrap_or(0)
            .saturating_add(1);
        let trailer = Trailer {
            generation,
            len: s.len,
        };
        let at = flash::image_capacity(&self.flash);
        self.flashing = None;
        self.flash
            .program(s.slot, at, &trailer.to_bytes())
            .map_err(|_| Refusal::FlashFault)?;
        let cfg = &self.cfg;
        if let Some(st) = self.slots.get_mut(s.slot.index()) {
            *st = flash::inspect(&self.flash, s.slot, cfg.expected_arch.as_ref(), &|img| {
                cfg.refusal(img, LOG).is_none()
            });
        }
        Ok(Response::Ack)
    }

    /// Answers one received frame (what [`protocol::FrameReader::push`] returned) and returns the wire bytes
    /// of the answer. A frame that does not decode is answered `Refused(BadFrame)` with sequence number
    /// `u32::MAX`, so the host resends at once instead of waiting for its timeout.
    pub fn on_frame(&mut self, frame: Result<&[u8], FrameError>) -> &[u8] {
        self.on_frame_with(frame, &mut NoModel)
    }

    /// [`Device::on_frame`] with `model` for [`PolicyKind::Model`] episodes.
    pub fn on_frame_with(
        &mut self,
        frame: Result<&[u8], FrameError>,
        model: &mut dyn ModelPolicy,
    ) -> &[u8] {
        let frame_crc = frame.map_or(0, |plain| IMAGE_CRC.checksum(plain));
        let decoded = frame.and_then(protocol::decode_frame::<Request<'_>>);
        let (seq, req) = match decoded {
            Ok(v) => v,
            Err(_) => {
                // Answered from its own buffer: the cached answer to the previous request stays, so a
                // resend of that request is still recognised.
                let n = protocol::encode_frame(
                    u32::MAX,
                    &Response::Refused(Refusal::BadFrame),
                    &mut self.scratch,
                    &mut self.bad_wire,
                )
                .unwrap_or(0);
                return self.bad_wire.get(..n).unwrap_or_default();
            }
        };
        if self.last == Some((seq, frame_crc)) {
            return self.last_wire.get(..self.last_len).unwrap_or_default();
        }
        let resp = self.handle_with(&req, model);
        let n =
            protocol::encode_frame(seq, &resp, &mut self.scratch, &mut self.last_wire).unwrap_or(0);
        self.last = Some((seq, frame_crc));
        self.last_len = n;
        self.last_wire.get(..n).unwrap_or_default()
    }
}
