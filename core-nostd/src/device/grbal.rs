//! GrBAL on the car ("Learning to Adapt in Dynamic, Real-World Environments through Meta-Reinforcement
//! Learning", Nagabandi et al., ICLR 2019): a version-3 image carries one network θ, its step size α and
//! window M ([`crate::image::format::GrbalSpec`]); before every control step the car adapts θ with one SGD
//! step on the last `min(M, n)` transitions of the running episode from its log ring
//! ([`crate::model::adapt`]; `n = 0` at the episode's first step: no step), into RAM beside the image, and
//! plans greedily (no epistemic σ, β = 0) on the adapted network with the firmware's iCEM
//! ([`crate::device::presets::CarPlanner`]).
//!
//! A transition `(obs, action, next_obs)` is the point with input `obs ++ action` and target
//! `next_obs − obs` (the network predicts the normalised state change; both are normalised with the
//! image's statistics inside the step).
//!
//! Memory: [`grbal_storage_len`] floats per planner, the adapted weights first, then the window's scratch.

use crate::control::icem::IcemConfig;
use crate::control::planning::Exploration;
use crate::device::car::{CAR_ACTION_DIM, CAR_DEPTH, CAR_INPUT_DIM, CAR_STATE_DIM, plan_once};
use crate::image::format::{IMAGE_CRC, ModelImage};
use crate::link::log::{Recent, Transition};
use crate::model::adapt::adapt_scratch_len;
use crate::model::ensemble::Ensemble;
use crate::model::mlp::{MlpParams, mlp_params};
use crate::model::norm::Normalizer;
use crate::model::weights::F32Slice;

/// Transitions of the probe window ([`probe_transition`]) the firmware adapts a GrBAL image on when it
/// times it (at most M of them).
pub const GRBAL_PROBE_WINDOW: usize = 64;

/// One car network (a GrBAL image's θ or θ') as an ensemble of one particle, hidden width `H`.
pub type CarNet<'a, const H: usize> = Ensemble<'a, CAR_INPUT_DIM, CAR_STATE_DIM, H, CAR_DEPTH, 1>;

/// Floats of a GrBAL planner's memory for a car network of hidden width `width` and a window of `window`
/// transitions: the adapted weights, then the adaptation step's scratch.
pub const fn grbal_storage_len(width: usize, window: usize) -> usize {
    mlp_params(CAR_INPUT_DIM, width, CAR_DEPTH, CAR_STATE_DIM)
        + adapt_scratch_len(CAR_INPUT_DIM, width, CAR_DEPTH, CAR_STATE_DIM, window)
}

/// The point of one record: input `obs ++ action`, target `next_obs − obs`; `None` for a record of other
/// dimensions.
fn point(t: &Transition) -> Option<([f32; CAR_INPUT_DIM], [f32; CAR_STATE_DIM])> {
    let mut x = [0.0f32; CAR_INPUT_DIM];
    let mut y = [0.0f32; CAR_STATE_DIM];
    if t.obs.len() != CAR_STATE_DIM
        || t.next_obs.len() != CAR_STATE_DIM
        || t.action.len() != CAR_ACTION_DIM
    {
        return None;
    }
    for (d, v) in x.iter_mut().zip(t.obs.iter().chain(&t.action)) {
        *d = *v;
    }
    for ((d, n), o) in y.iter_mut().zip(&t.next_obs).zip(&t.obs) {
        *d = n - o;
    }
    Some((x, y))
}

/// Adapts the GrBAL image's network (hidden width `H`) on the last `min(M, n)` records of `recent`
/// (records of other dimensions skipped) into the front of `storage`: the adapted weights θ' and the
/// number of points. `None` if the image is not a GrBAL image of that width or `storage` is shorter than
/// [`grbal_storage_len`]`(H, M)`.
pub fn adapt_car<'s, const H: usize>(
    image: &ModelImage<'_>,
    recent: Recent<'_>,
    storage: &'s mut [f32],
) -> Option<(&'s [f32], usize)> {
    type Net<'a, const H: usize> = MlpParams<'a, CAR_INPUT_DIM, H, CAR_DEPTH, CAR_STATE_DIM>;
    let spec = image.grbal()?;
    let window = spec.window as usize;
    if storage.len() < grbal_storage_len(H, window) {
        return None;
    }
    let net = Net::<H>::new(image.ensemble_weights()).ok()?;
    let norm = Normalizer::new(image.norm())?;
    let (adapted, scratch) = storage.split_at_mut_checked(Net::<H>::LEN)?;
    let scratch =
        scratch.get_mut(..adapt_scratch_len(CAR_INPUT_DIM, H, CAR_DEPTH, CAR_STATE_DIM, window))?;
    let points = recent.last(window).iter().filter_map(point);
    let n = net
        .sgd_step(
            image.arch().activation,
            &norm,
            points,
            spec.inner_lr,
            scratch,
            adapted,
        )
        .ok()?;
    Some((adapted, n))
}

/// The adapted network of [`adapt_car`]'s weights, to plan on.
pub fn adapted_net<'w, const H: usize>(
    image: &ModelImage<'_>,
    adapted: &'w [f32],
) -> Option<CarNet<'w, H>> {
    let arch = image.arch();
    CarNet::<H>::new(
        F32Slice::Aligned(adapted),
        None,
        arch.activation,
        arch.target,
        Normalizer::new(image.norm())?,
    )
    .ok()
}

/// What one timed GrBAL control step computed: the planned action, the network forwards of the plan,
/// the points adapted on, and the CRC-32C of the adapted weights' little-endian bytes (to compare builds
/// bit for bit without printing every weight).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GrbalStep {
    /// The planned action.
    pub action: [f32; CAR_ACTION_DIM],
    /// Forward passes of the plan.
    pub forwards: u32,
    /// Points of the adaptation window.
    pub points: usize,
    /// CRC-32C of θ' (little-endian bytes).
    pub weights_crc: u32,
}

/// CRC-32C of `values`' little-endian bytes.
pub fn weights_crc(values: &[f32]) -> u32 {
    let mut digest = IMAGE_CRC.digest();
    for v in values {
        digest.update(&v.to_le_bytes());
    }
    digest.finalize()
}

/// One GrBAL control step as the firmware times it: adapt on `recent` ([`adapt_car`]), then one greedy
/// plan of a fresh planner configured by `cfg` (seed 1) from `state` on the adapted network, reverse-parking
/// reward. `None` if the image is not a GrBAL image of width `H`, or a storage is too short.
pub fn grbal_plan_step<const H: usize>(
    cfg: IcemConfig,
    image: &ModelImage<'_>,
    recent: Recent<'_>,
    state: &[f32; CAR_STATE_DIM],
    storage: &mut [f32],
    plan_storage: &mut [f32],
) -> Option<GrbalStep> {
    let (adapted, points) = adapt_car::<H>(image, recent, storage)?;
    let net = adapted_net::<H>(image, adapted)?;
    let (action, forwards) = plan_once(
        cfg,
        crate::control::planning::Block::default(),
        &net,
        state,
        Exploration::Greedy,
        plan_storage,
    )?;
    Some(GrbalStep {
        action,
        forwards,
        points,
        weights_crc: weights_crc(adapted),
    })
}

/// The `k`-th transition of the probe window the firmware adapts on when it times a GrBAL image: the
/// probe input `k` ([`crate::device::probe::probe_input`]) as state and action, and a next state a small,
/// input-dependent step away.
pub fn probe_transition(k: u32) -> Transition {
    let mut x = [0.0f32; CAR_INPUT_DIM];
    crate::device::probe::probe_input(k, &mut x);
    let (obs, action) = x.split_at(CAR_STATE_DIM);
    let mut next = [0.0f32; CAR_STATE_DIM];
    for (i, (n, o)) in next.iter_mut().zip(obs).enumerate() {
        *n = o + 0.05 * (i as f32 + 1.0) * libm::sinf(o + action.iter().sum::<f32>());
    }
    let mut t = Transition::new(0, k, obs, action, &next, false).unwrap_or(Transition {
        seq: 0,
        episode: 0,
        step: k,
        obs: crate::control::ObsVec::new(),
        action: crate::control::ActionVec::new(),
        next_obs: crate::control::ObsVec::new(),
        done: false,
    });
    t.seq = k;
    t
}
