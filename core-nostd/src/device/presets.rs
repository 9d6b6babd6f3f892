//! The ensemble architectures the firmware is built for, shared by the firmware and the host tools.
//!
//! The car's dynamics model maps state (x, y, θ, v_x, v_y, ω) and action (steering, throttle) to the change
//! of the state, with K·L = 9 particles and two hidden layers.

use crate::control::planning::{EnsembleModel, QuantModel};
use crate::image::error::ImageError;
use crate::image::format::ModelImage;
use crate::model::actor::{Actor, ActorScratch};
use crate::model::arch::{Activation, Arch, Target};
use crate::model::ensemble::{Ensemble, EnsembleScratch, Prediction};
use crate::model::quant::{DualMac, Portable, QuantEnsemble};

use crate::device::car::plan_once;
pub use crate::device::car::{
    CAR_ACTION_DIM, CAR_DEPTH, CAR_INPUT_DIM, CAR_PARTICLES, CAR_PLAN_DIM, CAR_STATE_DIM,
};

/// A car ensemble with [`CAR_DEPTH`] hidden layers of `H` units.
pub type CarEnsemble<'a, const H: usize> =
    Ensemble<'a, CAR_INPUT_DIM, CAR_STATE_DIM, H, CAR_DEPTH, CAR_PARTICLES>;
/// The car ensemble with two hidden layers of 32 units.
pub type Car2x32<'a> = CarEnsemble<'a, 32>;
/// The car ensemble with two hidden layers of 64 units.
pub type Car2x64<'a> = CarEnsemble<'a, 64>;
/// The integer copy of a car ensemble with [`CAR_DEPTH`] hidden layers of `H` units (version-4 images).
pub type QuantCarEnsemble<'a, const H: usize> =
    QuantEnsemble<'a, CAR_INPUT_DIM, CAR_STATE_DIM, H, CAR_DEPTH, CAR_PARTICLES>;

/// A named firmware architecture.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Preset {
    /// Name used on the command line (`--arch`).
    pub name: &'static str,
    /// Hidden width.
    pub width: u16,
}

/// Every architecture a firmware build supports.
pub const PRESETS: [Preset; 2] = [
    Preset {
        name: "car-2x32",
        width: 32,
    },
    Preset {
        name: "car-2x64",
        width: 64,
    },
];

impl Preset {
    /// The preset's architecture with the given activation.
    pub const fn arch(&self, activation: Activation) -> Arch {
        Arch {
            input_dim: CAR_INPUT_DIM as u16,
            output_dim: CAR_STATE_DIM as u16,
            width: self.width,
            depth: CAR_DEPTH as u8,
            activation,
            particles: CAR_PARTICLES as u16,
            target: Target::Delta,
        }
    }

    /// Looks a preset up by name.
    pub fn by_name(name: &str) -> Option<Preset> {
        PRESETS.iter().copied().find(|p| p.name == name)
    }

    /// The preset an architecture belongs to, if any (activation does not matter).
    pub fn of(arch: &Arch) -> Option<Preset> {
        PRESETS
            .iter()
            .copied()
            .find(|p| p.arch(arch.activation) == *arch)
    }
}

/// The car's SAC actor with two hidden layers of 32 units (observation → steering, throttle).
pub type CarActor2x32<'a> = Actor<'a, CAR_STATE_DIM, 32, CAR_DEPTH, CAR_ACTION_DIM>;
/// The car's SAC actor with two hidden layers of 64 units.
pub type CarActor2x64<'a> = Actor<'a, CAR_STATE_DIM, 64, CAR_DEPTH, CAR_ACTION_DIM>;
/// Hidden widths of the car actors a firmware runs (two hidden layers each).
pub const CAR_ACTOR_WIDTHS: [u16; 2] = [32, 64];

/// Whether the image's actor is one of the car actors ([`CarActor2x32`], [`CarActor2x64`]).
pub fn is_car_actor(image: &ModelImage<'_>) -> bool {
    image.actor().is_some_and(|a| {
        CAR_ACTOR_WIDTHS.contains(&a.arch.width)
            && a.arch == CarActor2x32::arch(a.arch.activation).with_width(a.arch.width)
    })
}

/// Runs the image's actor with whichever car actor it is (what a firmware computes): the deterministic
/// action for `obs`. [`ImageError::MissingSection`] without an actor, [`ImageError::InvalidActor`] for an
/// actor of other sizes.
pub fn act_car(
    image: &ModelImage<'_>,
    obs: &[f32; CAR_STATE_DIM],
) -> Result<[f32; CAR_ACTION_DIM], ImageError> {
    let mut action = [0.0f32; CAR_ACTION_DIM];
    let width = image.actor().map(|a| a.arch.width);
    match width {
        Some(32) => {
            CarActor2x32::from_image(image)?.act(obs, &mut ActorScratch::new(), &mut action)
        }
        Some(64) => {
            CarActor2x64::from_image(image)?.act(obs, &mut ActorScratch::new(), &mut action)
        }
        Some(_) => return Err(ImageError::InvalidActor),
        None => {
            return Err(ImageError::MissingSection {
                kind: crate::image::format::SECTION_ACTOR,
            });
        }
    }
    Ok(action)
}

/// Car state plus action, the input of a car ensemble.
pub type CarInput = [f32; CAR_INPUT_DIM];

/// Runs the image's ensemble with whichever preset it is built for (what a firmware of that preset would
/// compute); [`ImageError::ArchMismatch`] if it matches none.
pub fn predict_car(
    image: &ModelImage<'_>,
    input: &CarInput,
) -> Result<Prediction<CAR_STATE_DIM>, ImageError> {
    let mut out = Prediction::default();
    match Preset::of(image.arch()).map(|p| p.width) {
        Some(32) => {
            Car2x32::from_image(image)?.predict(input, &mut EnsembleScratch::new(), &mut out)
        }
        Some(64) => {
            Car2x64::from_image(image)?.predict(input, &mut EnsembleScratch::new(), &mut out)
        }
        _ => {
            return Err(ImageError::ArchMismatch {
                expected: PRESETS[0].arch(image.arch().activation),
                found: *image.arch(),
            });
        }
    }
    Ok(out)
}

/// [`predict_car`] with the image's 16-bit integer copy (format version 4, portable kernel: the bits the car's
/// `SMLAD`s give): `None` when the image carries none.
pub fn predict_car_integer(
    image: &ModelImage<'_>,
    input: &CarInput,
) -> Result<Option<Prediction<CAR_STATE_DIM>>, ImageError> {
    if image.quant().is_none() {
        return Ok(None);
    }
    let mut out = Prediction::default();
    let mut particles = [[0.0f32; CAR_STATE_DIM]; CAR_PARTICLES];
    match Preset::of(image.arch()).map(|p| p.width) {
        Some(32) => QuantCarEnsemble::<32>::from_image(image)?.predict::<Portable>(
            input,
            &mut particles,
            &mut out,
        ),
        Some(64) => QuantCarEnsemble::<64>::from_image(image)?.predict::<Portable>(
            input,
            &mut particles,
            &mut out,
        ),
        _ => {
            return Err(ImageError::ArchMismatch {
                expected: PRESETS[0].arch(image.arch().activation),
                found: *image.arch(),
            });
        }
    }
    Ok(Some(out))
}

/// The compact iCEM configuration that the firmware times (population 32, horizon 10, 3 iterations, 4
/// elites; the other settings are iCEM's defaults) and whose storage it reserves: eight times too slow for
/// the car's 30 Hz loop on the Cortex-M4F, where the firmware plans with [`DEVICE_PLAN`] instead.
pub const COMPACT_PLAN: crate::control::icem::IcemConfig = crate::control::icem::IcemConfig {
    horizon: 10,
    population: 32,
    elites: 4,
    iterations: 3,
    decay: 1.25,
    alpha: 0.1,
    init_std: 0.5,
    noise_beta: 2.0,
    keep_fraction: 0.3,
};
/// The iCEM configuration the car's firmware plans with in its control loop (serial-link build, 2×32
/// ensemble): population 8, horizon 8, 1 iteration, 4 elites, the rest as [`COMPACT_PLAN`]. Under
/// `qemu-system-arm -icount shift=0` one optimistic step takes about 3.8 M instructions, two thirds of a 30 Hz
/// period at 168 MHz and one instruction per cycle, leaving room for slower real cycles and the rest of
/// the control step; [`COMPACT_PLAN`] takes 45 M (README, `firmware-sim qemu`).
pub const DEVICE_PLAN: crate::control::icem::IcemConfig = sweep_config(8, 8, 1, 4);
/// The iCEM configuration the Cortex-M7 build's control loop plans with ([`McuTarget::CortexM7`]).
pub const DEVICE_PLAN_M7: crate::control::icem::IcemConfig = sweep_config(24, 10, 2, 4);

/// A microcontroller the firmware is built for: its clock, its 30 Hz cycle budget and the planner
/// configuration its control loop runs (chosen at build time: the firmware's feature `cortex-m7`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum McuTarget {
    /// A Cortex-M4F at 168 MHz (STM32F4 class; QEMU's `mps2-an386`).
    CortexM4F,
    /// A Cortex-M7 at 480 MHz (STM32H7 class, as flight controllers use; QEMU's `mps2-an500`).
    CortexM7,
}

impl McuTarget {
    /// Every target, the car's first.
    pub const ALL: [McuTarget; 2] = [McuTarget::CortexM4F, McuTarget::CortexM7];

    /// The name used on the command line.
    pub const fn name(self) -> &'static str {
        match self {
            McuTarget::CortexM4F => "cortex-m4f",
            McuTarget::CortexM7 => "cortex-m7",
        }
    }

    /// Looks a target up by [`McuTarget::name`].
    pub fn by_name(name: &str) -> Option<McuTarget> {
        Self::ALL.into_iter().find(|t| t.name() == name)
    }

    /// The code an image names the target by (`crate::image::format::SECTION_TARGET`): 1 for the
    /// Cortex-M4F, 2 for the Cortex-M7.
    pub const fn code(self) -> u32 {
        match self {
            McuTarget::CortexM4F => 1,
            McuTarget::CortexM7 => 2,
        }
    }

    /// The target of a [`McuTarget::code`].
    pub fn by_code(code: u32) -> Option<McuTarget> {
        Self::ALL.into_iter().find(|t| t.code() == code)
    }

    /// Core clock in Hz.
    pub const fn clock_hz(self) -> u64 {
        match self {
            McuTarget::CortexM4F => 168_000_000,
            McuTarget::CortexM7 => 480_000_000,
        }
    }

    /// Cycles of one 30 Hz control period.
    pub const fn control_budget_cycles(self) -> u64 {
        self.clock_hz() / 30
    }

    /// The planner configuration of this target's control loop.
    pub const fn device_plan(self) -> crate::control::icem::IcemConfig {
        match self {
            McuTarget::CortexM4F => DEVICE_PLAN,
            McuTarget::CortexM7 => DEVICE_PLAN_M7,
        }
    }
}

/// Transition records the serial-link firmware's log ring holds (`firmware-sim/firmware`, feature
/// `serial-link`).
pub const SERIAL_LINK_LOG: usize = 256;
/// The longest GrBAL window the serial-link firmware adapts on: it reserves
/// [`crate::device::grbal::grbal_storage_len`]`(32, SERIAL_LINK_GRBAL_WINDOW)` floats (memory for its whole
/// log ring would not leave the planners room in the M4F's RAM: `docs/performance.md`) and refuses a longer
/// window when the image is flashed ([`crate::device::firmware::GRBAL_WINDOW_CODE`]), so that every GrBAL
/// image it takes plans. Twice the PACOH-RL re-implementation's M = 32. A host checks a GrBAL window against
/// this before it runs episodes on that firmware.
pub const SERIAL_LINK_GRBAL_WINDOW: usize = 64;
/// Storage floats of [`COMPACT_PLAN`] with [`CAR_PLAN_DIM`] dimensions ([`crate::control::icem::Icem::storage_len`]).
pub const COMPACT_PLAN_STORAGE: usize =
    (3 + COMPACT_PLAN.population + COMPACT_PLAN.elites) * COMPACT_PLAN.horizon * CAR_PLAN_DIM
        + COMPACT_PLAN.population;
/// The car's optimism β (the reference's RC-car value).
pub const CAR_BETA: f32 = 0.25;
/// The start state of the timed control step: the car's reset pose at rest.
pub const PLAN_PROBE_STATE: [f32; CAR_STATE_DIM] =
    [-1.04, -1.42, core::f32::consts::FRAC_PI_2, 0.0, 0.0, 0.0];

/// Instructions of one 30 Hz control period on a 168 MHz Cortex-M4F at one instruction per cycle
/// (168 MHz / 30 Hz): the budget the firmware's timed planner configurations are held against.
pub const CONTROL_BUDGET_INSTRUCTIONS: u64 = 168_000_000 / 30;
/// The planner configurations the firmware times after [`COMPACT_PLAN`] (9 particles, optimistic over
/// [`CAR_PLAN_DIM`] dimensions), from large to small, to find the largest that fits a control period: each
/// fits in [`COMPACT_PLAN_STORAGE`]. `(population, horizon, iterations, elites)`; the rest as
/// [`COMPACT_PLAN`].
pub const PLAN_SWEEP: [crate::control::icem::IcemConfig; 10] = [
    sweep_config(32, 10, 2, 4),
    sweep_config(24, 10, 2, 4),
    sweep_config(16, 10, 2, 4),
    sweep_config(16, 8, 1, 4),
    sweep_config(10, 10, 1, 4),
    sweep_config(8, 10, 1, 4),
    sweep_config(12, 6, 1, 4),
    sweep_config(8, 8, 1, 4),
    sweep_config(8, 6, 1, 4),
    sweep_config(6, 5, 1, 3),
];

/// Every planner configuration the firmware times, in the order of its `PLAN` lines: [`COMPACT_PLAN`], then
/// [`PLAN_SWEEP`].
// Evaluated at compile time: an index out of bounds would fail the build, not panic on the car.
#[allow(clippy::indexing_slicing)]
pub const TIMED_PLANS: [crate::control::icem::IcemConfig; 11] = {
    let mut all = [COMPACT_PLAN; 11];
    let mut k = 0;
    while k < PLAN_SWEEP.len() {
        all[k + 1] = PLAN_SWEEP[k];
        k += 1;
    }
    all
};

const fn sweep_config(
    population: usize,
    horizon: usize,
    iterations: usize,
    elites: usize,
) -> crate::control::icem::IcemConfig {
    crate::control::icem::IcemConfig {
        horizon,
        population,
        elites,
        iterations,
        ..COMPACT_PLAN
    }
}

/// One optimistic control step of a planner configured by `cfg` (a fresh planner whose seed is one) on `ensemble` from
/// `state`, reverse-parking reward, the ensemble evaluated in blocks of `block` (the same bits for every
/// block): the action and the number of ensemble forwards. `None` if `storage` is shorter than
/// [`crate::control::icem::Icem::storage_len`] or `cfg` is invalid. The firmware's timed steps and the host's
/// golden values both call this.
pub fn car_plan_step<const H: usize>(
    cfg: crate::control::icem::IcemConfig,
    block: crate::control::planning::Block,
    ensemble: &CarEnsemble<'_, H>,
    state: &[f32; CAR_STATE_DIM],
    storage: &mut [f32],
) -> Option<([f32; CAR_ACTION_DIM], u32)> {
    use crate::control::planning::Exploration;
    plan_once(
        cfg,
        block,
        ensemble,
        state,
        Exploration::Optimistic { beta: CAR_BETA },
        storage,
    )
}

/// [`car_plan_step`] on the integer copy of a car ensemble (format version 4), its multiply-adds by the
/// kernel `K` (the same bits for every kernel): the action and the number of ensemble forwards.
pub fn car_plan_step_integer<const H: usize, K: DualMac>(
    cfg: crate::control::icem::IcemConfig,
    ensemble: &QuantCarEnsemble<'_, H>,
    state: &[f32; CAR_STATE_DIM],
    storage: &mut [f32],
) -> Option<([f32; CAR_ACTION_DIM], u32)> {
    use crate::control::planning::Exploration;
    let mut model = QuantModel::<_, _, _, _, _, K>::new(ensemble);
    let action = crate::device::car::plan_step(
        cfg,
        &mut model,
        state,
        Exploration::Optimistic { beta: CAR_BETA },
        storage,
    )?;
    Some((action, model.forwards))
}

/// The car's policy for [`crate::link::protocol::PolicyKind::Model`] episodes, chosen by the active image: its SAC
/// actor if it carries one ([`act_car`]; β is then ignored: optimism was part of the actor's training), else
/// iCEM (warm-started from step to step) on its ensemble, whichever preset it is, with the reverse-parking
/// reward, optimistic over 6 hallucinated controls (greedy when β = 0). A GrBAL image (one network of a
/// preset's shape, [`crate::device::grbal`]) is adapted on the episode's recent transitions before every
/// step, then planned on greedily whatever β (GrBAL has no epistemic σ), when the planner was given the
/// memory for it ([`CarPlanner::with_grbal`]). Storage `S` as in [`crate::control::icem::Icem`].
pub struct CarPlanner<S, K = Portable> {
    icem: crate::control::icem::Icem<S>,
    grbal: Option<S>,
    kernel: core::marker::PhantomData<K>,
}

impl<S: AsMut<[f32]> + AsRef<[f32]>> CarPlanner<S> {
    /// A planner with `cfg`; `storage` needs [`crate::control::icem::Icem::storage_len`]`(cfg, CAR_PLAN_DIM)` floats.
    pub fn new(
        cfg: crate::control::icem::IcemConfig,
        storage: S,
        seed: u64,
    ) -> Result<Self, crate::control::icem::IcemError> {
        let low = [-1.0f32; CAR_PLAN_DIM];
        let high = [1.0f32; CAR_PLAN_DIM];
        Ok(Self {
            icem: crate::control::icem::Icem::new(cfg, &low, &high, seed, storage)?,
            grbal: None,
            kernel: core::marker::PhantomData,
        })
    }
}

impl<S: AsMut<[f32]> + AsRef<[f32]>, K> CarPlanner<S, K> {
    /// The planner computing the multiply-adds of integer images (version 4) with the kernel `K2` (a
    /// firmware's `SMLAD`; the same bits as [`Portable`]).
    pub fn with_kernel<K2>(self) -> CarPlanner<S, K2> {
        CarPlanner {
            icem: self.icem,
            grbal: self.grbal,
            kernel: core::marker::PhantomData,
        }
    }

    /// The planner with `storage` for GrBAL images: it accepts those whose adaptation window fits,
    /// [`crate::device::grbal::grbal_storage_len`]`(width, M) ≤ storage.len()`.
    pub fn with_grbal(mut self, storage: S) -> Self {
        self.grbal = Some(storage);
        self
    }

    /// Whether the GrBAL memory holds the adaptation of `image`'s network.
    fn grbal_fits(&self, image: &ModelImage<'_>) -> bool {
        let (Some(spec), Some(storage)) = (image.grbal(), self.grbal.as_ref()) else {
            return false;
        };
        let net = Arch {
            particles: CAR_PARTICLES as u16,
            ..*image.arch()
        };
        Preset::of(&net).is_some_and(|p| {
            crate::device::grbal::grbal_storage_len(p.width.into(), spec.window as usize)
                <= storage.as_ref().len()
        })
    }

    /// Adapts the GrBAL image's network of width `H` on `recent`, then plans greedily on it.
    fn adapt_and_plan<const H: usize>(
        &mut self,
        image: &ModelImage<'_>,
        obs: &[f32],
        recent: crate::link::log::Recent<'_>,
        out: &mut [f32],
    ) -> bool {
        use crate::device::grbal::{adapt_car, adapted_net};
        let Some(storage) = self.grbal.as_mut() else {
            return false;
        };
        let Some((adapted, _)) = adapt_car::<H>(image, recent, storage.as_mut()) else {
            return false;
        };
        adapted_net::<H>(image, adapted)
            .is_some_and(|net| plan(&mut self.icem, &mut EnsembleModel::new(&net), obs, 0.0, out))
    }
}

/// iCEM on the integer copy (width `H`, multiply-adds by `K`) of the car image `image` from `obs`.
fn plan_integer<const H: usize, S: AsMut<[f32]> + AsRef<[f32]>, K: DualMac>(
    icem: &mut crate::control::icem::Icem<S>,
    image: &ModelImage<'_>,
    obs: &[f32],
    beta: f32,
    out: &mut [f32],
) -> bool {
    QuantCarEnsemble::<H>::from_image(image).is_ok_and(|e| {
        plan(
            icem,
            &mut QuantModel::<_, _, _, _, _, K>::new(&e),
            obs,
            beta,
            out,
        )
    })
}

/// iCEM on a car model from `obs`: optimistic with `beta > 0`, greedy otherwise.
fn plan<S: AsMut<[f32]> + AsRef<[f32]>>(
    icem: &mut crate::control::icem::Icem<S>,
    model: &mut impl crate::control::planning::DynamicsModel,
    obs: &[f32],
    beta: f32,
    out: &mut [f32],
) -> bool {
    {
        use crate::control::planning::{Exploration, ModelObjective};
        let mode = if beta > 0.0 {
            Exploration::Optimistic { beta }
        } else {
            Exploration::Greedy
        };
        let Some(mut obj) = ModelObjective::new(
            model,
            obs,
            CAR_ACTION_DIM,
            crate::control::reward::Task::car_parking(),
            mode,
        ) else {
            return false;
        };
        icem.plan(&mut obj, out).is_ok()
    }
}

impl<S: AsMut<[f32]> + AsRef<[f32]>, K: DualMac> crate::device::firmware::ModelPolicy
    for CarPlanner<S, K>
{
    fn accepts(&self, image: &ModelImage<'_>) -> bool {
        if image.grbal().is_some() {
            return image.arch().target == Target::Delta && self.grbal_fits(image);
        }
        Preset::of(image.arch()).is_some()
            && image.arch().target == Target::Delta
            && (image.actor().is_none() || is_car_actor(image))
    }

    fn reset(&mut self, seed: u64) {
        self.icem.reset();
        self.icem.reseed(seed);
    }

    fn act(
        &mut self,
        image: &ModelImage<'_>,
        obs: &[f32],
        beta: f32,
        recent: crate::link::log::Recent<'_>,
        out: &mut [f32],
    ) -> bool {
        let (Ok(obs), Ok(out)) = (
            <&[f32; CAR_STATE_DIM]>::try_from(obs),
            <&mut [f32; CAR_ACTION_DIM]>::try_from(out),
        ) else {
            return false;
        };
        if image.actor().is_some() {
            return act_car(image, obs).map(|a| *out = a).is_ok();
        }
        if image.grbal().is_some() {
            return match image.arch().width {
                32 => self.adapt_and_plan::<32>(image, obs, recent, out),
                64 => self.adapt_and_plan::<64>(image, obs, recent, out),
                _ => false,
            };
        }
        let icem = &mut self.icem;
        let width = Preset::of(image.arch()).map(|p| p.width);
        if image.quant().is_some() {
            return match width {
                Some(32) => plan_integer::<32, S, K>(icem, image, obs, beta, out),
                Some(64) => plan_integer::<64, S, K>(icem, image, obs, beta, out),
                _ => false,
            };
        }
        match width {
            Some(32) => Car2x32::from_image(image)
                .is_ok_and(|e| plan(icem, &mut EnsembleModel::new(&e), obs, beta, out)),
            Some(64) => Car2x64::from_image(image)
                .is_ok_and(|e| plan(icem, &mut EnsembleModel::new(&e), obs, beta, out)),
            _ => false,
        }
    }
}
