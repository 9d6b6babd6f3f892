//! Posterior → model image: the trained particles in the core's panel layout
//! ([`pacoh_core::model::mlp::weight_index`]), the normalisation, and each particle's learned likelihood std as
//! the aleatoric section (normalised output units, as the image format defines it).

use anyhow::{Result, bail};
use pacoh_core::model::mlp::weight_index;
use pacoh_core::{Arch, ImageContents, ModelImage, Target};

use crate::bayes::bnn::Posterior;
use crate::numerics::net::MlpShape;

/// Encodes an image into a byte vector.
pub fn encode(contents: &ImageContents<'_>) -> Result<Vec<u8>> {
    let mut buf = vec![0u8; contents.encoded_len()?];
    let n = contents.encode(&mut buf)?;
    buf.truncate(n);
    Ok(buf)
}

/// `image` written again with the integer copy `quant` and the target code `target` in place of its own
/// (everything else kept: ensemble, aleatoric stds, actor, GrBAL section).
pub fn reencode(
    image: &ModelImage<'_>,
    quant: Option<&[u8]>,
    target: Option<u32>,
) -> Result<Vec<u8>> {
    let weights: Vec<f32> = image.ensemble_weights().iter().collect();
    let aleatoric: Option<Vec<f32>> = image.aleatoric_std().map(|a| a.iter().collect());
    let actor = image.actor().map(|a| {
        let values = |v: pacoh_core::model::weights::F32Slice<'_>| v.iter().collect::<Vec<f32>>();
        (a.arch, values(a.weights), values(a.low), values(a.high))
    });
    encode(&ImageContents {
        arch: image.arch(),
        norm: image.norm(),
        weights: &weights,
        aleatoric_std: aleatoric.as_deref(),
        actor: actor
            .as_ref()
            .map(|(arch, weights, low, high)| pacoh_core::ActorContents {
                arch,
                weights,
                low,
                high,
            }),
        grbal: image.grbal(),
        quant,
        target,
    })
}

/// A count as the image format's 16-bit field; `what` names it in the error.
fn small(v: usize, what: &str) -> Result<u16> {
    u16::try_from(v).map_err(|_| anyhow::anyhow!("{what} {v} does not fit the image format"))
}

/// `(input_dim, output_dim, width, depth)` of `s` as the image format stores them; refused for hidden
/// layers of different widths or sizes beyond the format's fields (`what` names the network).
fn image_sizes(s: &MlpShape, what: &str) -> Result<(u16, u16, u16, u8)> {
    let width = s.hidden[0];
    if s.hidden.iter().any(|&w| w != width) {
        bail!(
            "the model image needs {what} hidden layers of one width, this one has {:?}",
            s.hidden
        );
    }
    Ok((
        small(s.input_dim, &format!("{what} input dimension"))?,
        small(s.output_dim, &format!("{what} output dimension"))?,
        small(width, &format!("{what} width"))?,
        u8::try_from(s.hidden.len())
            .map_err(|_| anyhow::anyhow!("{what}: too many hidden layers"))?,
    ))
}

/// The image architecture of a posterior; refused when the image format cannot describe it (hidden layers
/// of different widths, sizes beyond the format's limits).
pub fn arch_of(p: &Posterior) -> Result<Arch> {
    let particles = small(p.particles.len(), "particle count")?;
    network_arch(&p.shape, particles, p.target, "model")
}

/// The image architecture of `particles` networks of `shape` predicting `target`, checked against the
/// format's limits (`what` names the networks in the error).
fn network_arch(shape: &MlpShape, particles: u16, target: Target, what: &str) -> Result<Arch> {
    let (input_dim, output_dim, width, depth) = image_sizes(shape, what)?;
    let arch = Arch {
        input_dim,
        output_dim,
        width,
        depth,
        activation: shape.activation,
        particles,
        target,
    };
    arch.validate()
        .map_err(|e| anyhow::anyhow!("the image format cannot hold this {what}: {e}"))?;
    Ok(arch)
}

/// The model image of a GrBAL model (format version 3): its one network θ in the image layout as an
/// ensemble of one particle, its normalisation, and the GrBAL section (step size α, window M), which the
/// car adapts on before every control step (`pacoh_core::device::grbal`). Refused when the image format
/// cannot describe the network, or α or M is out of the format's range.
pub fn grbal_image(m: &crate::grbal::GrbalModel) -> Result<Vec<u8>> {
    if m.params.len() != m.shape.n_params() {
        bail!(
            "the GrBAL network has {} parameters, its shape needs {}",
            m.params.len(),
            m.shape.n_params()
        );
    }
    let arch = network_arch(&m.shape, 1, Target::Delta, "GrBAL network")?;
    let window = u32::try_from(m.window)
        .map_err(|_| anyhow::anyhow!("the GrBAL window {} does not fit the image", m.window))?;
    let mut weights = Vec::with_capacity(m.params.len());
    to_image_layout(&m.shape, &m.params, &mut weights);
    encode(&ImageContents {
        arch: &arch,
        norm: &m.norm,
        weights: &weights,
        aleatoric_std: None,
        actor: None,
        grbal: Some(pacoh_core::image::format::GrbalSpec {
            inner_lr: m.inner_lr,
            window,
        }),
        quant: None,
        target: None,
    })
}

/// One particle's network parameters from the training layout into the image layout.
pub fn to_image_layout(shape: &MlpShape, params: &[f32], out: &mut Vec<f32>) {
    let mut off = 0;
    for (fi, fo) in shape.layers() {
        let start = out.len();
        out.resize(start + fi * fo, 0.0);
        for c in 0..fi {
            for r in 0..fo {
                out[start + weight_index(fi, fo, r, c)] = params[off + c * fo + r];
            }
        }
        out.extend_from_slice(&params[off + fi * fo..off + fi * fo + fo]);
        off += fi * fo + fo;
    }
}

/// A trained actor as the image carries it: a network in the training layout of [`crate::numerics::net`] whose outputs
/// are the pre-`tanh` means of the true actions, and the action bounds (see [`pacoh_core::model::actor`]).
#[derive(Clone, Copy, Debug)]
pub struct ActorExport<'a> {
    /// The network's shape (hidden layers of one width).
    pub shape: &'a MlpShape,
    /// Its parameters, training layout.
    pub params: &'a [f32],
    /// Lower action bounds.
    pub low: &'a [f32],
    /// Upper action bounds.
    pub high: &'a [f32],
}

/// The image architecture of an actor network.
pub fn actor_arch_of(s: &MlpShape) -> Result<pacoh_core::ActorArch> {
    let (state_dim, action_dim, width, depth) = image_sizes(s, "actor")?;
    Ok(pacoh_core::ActorArch {
        state_dim,
        action_dim,
        width,
        depth,
        activation: s.activation,
    })
}

/// The model image of a posterior.
pub fn posterior_image(p: &Posterior) -> Result<Vec<u8>> {
    image_with_actor(p, None)
}

/// The model image of a posterior with the SAC actor the car runs instead of planning (format version 2;
/// version 1 without an actor). The encoder refuses an actor that does not fit the model (its input must be
/// the model's state, its output the model's actions).
pub fn image_with_actor(p: &Posterior, actor: Option<ActorExport<'_>>) -> Result<Vec<u8>> {
    let arch = arch_of(p)?;
    let n = p.shape.n_params();
    let mut weights = Vec::with_capacity(p.particles.len() * n);
    let mut aleatoric = Vec::with_capacity(p.particles.len() * p.shape.output_dim);
    for th in &p.particles {
        to_image_layout(&p.shape, &th[..n], &mut weights);
        aleatoric.extend(th[n..].iter().map(|s| s.exp()));
    }
    let actor_arch = actor.map(|a| actor_arch_of(a.shape)).transpose()?;
    let mut actor_weights = Vec::new();
    if let Some(a) = &actor {
        if a.params.len() != a.shape.n_params() {
            bail!(
                "the actor has {} parameters, its shape needs {}",
                a.params.len(),
                a.shape.n_params()
            );
        }
        to_image_layout(a.shape, a.params, &mut actor_weights);
    }
    encode(&ImageContents {
        arch: &arch,
        norm: &p.norm,
        weights: &weights,
        aleatoric_std: Some(&aleatoric),
        actor: actor
            .zip(actor_arch.as_ref())
            .map(|(a, arch)| pacoh_core::ActorContents {
                arch,
                weights: &actor_weights,
                low: a.low,
                high: a.high,
            }),
        grbal: None,
        quant: None,
        target: None,
    })
}

/// One particle's network parameters from the image layout back into the training layout (the inverse of
/// [`to_image_layout`]).
pub fn from_image_layout(shape: &MlpShape, image: &[f32], out: &mut Vec<f32>) {
    let mut off = 0;
    for (fi, fo) in shape.layers() {
        let start = out.len();
        out.resize(start + fi * fo, 0.0);
        for c in 0..fi {
            for r in 0..fo {
                out[start + c * fo + r] = image[off + weight_index(fi, fo, r, c)];
            }
        }
        out.extend_from_slice(&image[off + fi * fo..off + fi * fo + fo]);
        off += fi * fo + fo;
    }
}

/// A model image read back as a posterior (any architecture the format describes): its particles in the
/// training layout, with the image's aleatoric std as each particle's likelihood std (1 in normalised units
/// when the image has none).
pub fn posterior_from_image(image: &pacoh_core::ModelImage<'_>) -> Posterior {
    let a = image.arch();
    let shape = MlpShape {
        input_dim: a.input_dim.into(),
        hidden: vec![a.width.into(); a.depth.into()],
        output_dim: a.output_dim.into(),
        activation: a.activation,
    };
    let n = shape.n_params();
    let weights: Vec<f32> = image.ensemble_weights().iter().collect();
    let ale: Option<Vec<f32>> = image.aleatoric_std().map(|s| s.iter().collect());
    let d = shape.output_dim;
    let particles = (0..usize::from(a.particles))
        .map(|p| {
            let mut th = Vec::with_capacity(n + d);
            from_image_layout(&shape, &weights[p * n..(p + 1) * n], &mut th);
            th.extend((0..d).map(|o| ale.as_ref().map_or(0.0, |s| s[p * d + o].ln())));
            th
        })
        .collect();
    Posterior {
        shape,
        norm: image.norm().clone(),
        target: a.target,
        particles,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pacoh_core::model::ensemble::{Ensemble, EnsembleScratch};
    use pacoh_core::{Activation, ModelImage, NormStats, Prediction, Target};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A car posterior (2×32, 9 particles) with a non-trivial state normalisation, and a random actor.
    fn car_posterior_and_policy(
        width: usize,
        act: Activation,
    ) -> (Posterior, crate::policy::sac::Policy) {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let shape = MlpShape {
            input_dim: 8,
            hidden: vec![32, 32],
            output_dim: 6,
            activation: Activation::Relu,
        };
        let particles: Vec<Vec<f32>> = (0..9)
            .map(|_| {
                (0..shape.n_params() + 6)
                    .map(|_| rng.random_range(-0.5f32..0.5))
                    .collect()
            })
            .collect();
        let mean: Vec<f32> = (0..8).map(|k| 0.3 * k as f32 - 1.0).collect();
        let std: Vec<f32> = (0..8).map(|k| 0.5 + 0.2 * k as f32).collect();
        let post = Posterior {
            shape,
            norm: NormStats::from_slices(&mean, &std, &[0.0; 6], &[1.0; 6]).unwrap(),
            target: Target::Delta,
            particles,
        };
        let actor = MlpShape {
            input_dim: 6,
            hidden: vec![width, width],
            output_dim: 4,
            activation: act,
        };
        let mut params = vec![0.0; actor.n_params()];
        actor.glorot_init(&mut rng, &mut params);
        let policy = crate::policy::sac::Policy {
            shape: actor,
            params,
            obs_mean: mean[..6].to_vec(),
            obs_std: std[..6].to_vec(),
            low: vec![-1.0; 2],
            high: vec![1.0; 2],
            action_dim: 2,
            state_dim: 6,
            mode: crate::policy::sac::SacMode::GreedySample,
        };
        (post, policy)
    }

    #[test]
    fn the_cars_actor_acts_as_the_host_policy() {
        // host (`Policy::act`, `net::forward`) == core (`presets::act_car` on the exported image), within rounding
        for (width, act) in [(64, Activation::Relu), (32, Activation::Tanh)] {
            let (post, policy) = car_posterior_and_policy(width, act);
            let (shape, params) = policy.deploy_network();
            let bytes = image_with_actor(
                &post,
                Some(ActorExport {
                    shape: &shape,
                    params: &params,
                    low: &policy.low,
                    high: &policy.high,
                }),
            )
            .unwrap();
            let image = ModelImage::parse(&bytes).unwrap();
            assert_eq!(image.version(), 2);
            assert!(pacoh_core::device::presets::is_car_actor(&image));
            let mut rng = ChaCha8Rng::seed_from_u64(1);
            let mut worst = 0.0f32;
            for _ in 0..50 {
                let obs: [f32; 6] = std::array::from_fn(|_| rng.random_range(-3.0f32..3.0));
                let host = policy.act(&obs);
                let core = pacoh_core::device::presets::act_car(&image, &obs).unwrap();
                for (h, c) in host.iter().zip(core) {
                    worst = worst.max((h - c).abs());
                }
            }
            assert!(worst < 1e-5, "host vs core actor: {worst}");
            // the ensemble part is the planning image's
            let plain = posterior_image(&post).unwrap();
            let plain = ModelImage::parse(&plain).unwrap();
            assert!(
                image
                    .ensemble_weights()
                    .iter()
                    .eq(plain.ensemble_weights().iter())
            );
        }
    }

    #[test]
    fn an_actor_for_other_dimensions_is_refused() {
        let (post, _) = car_posterior_and_policy(32, Activation::Relu);
        for (input_dim, output_dim) in [(5, 2), (6, 3)] {
            let shape = MlpShape {
                input_dim,
                hidden: vec![32, 32],
                output_dim,
                activation: Activation::Relu,
            };
            let params = vec![0.1; shape.n_params()];
            let bounds = vec![1.0; output_dim];
            let low: Vec<f32> = bounds.iter().map(|b| -b).collect();
            let e = image_with_actor(
                &post,
                Some(ActorExport {
                    shape: &shape,
                    params: &params,
                    low: &low,
                    high: &bounds,
                }),
            )
            .unwrap_err();
            assert!(format!("{e:#}").contains("actor does not fit"), "{e:#}");
        }
    }

    #[test]
    fn an_image_reads_back_as_the_posterior_it_came_from() {
        let shape = MlpShape {
            input_dim: 3,
            hidden: vec![10, 10, 10],
            output_dim: 2,
            activation: Activation::Relu,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let particles: Vec<Vec<f32>> = (0..3)
            .map(|_| {
                (0..shape.n_params() + 2)
                    .map(|_| rng.random_range(-1.0f32..1.0))
                    .collect()
            })
            .collect();
        let post = Posterior {
            shape,
            norm: NormStats::identity(3, 2),
            target: Target::Delta,
            particles,
        };
        let bytes = posterior_image(&post).unwrap();
        let back = posterior_from_image(&ModelImage::parse(&bytes).unwrap());
        assert_eq!(back.shape, post.shape);
        assert_eq!(back.target, post.target);
        let n = post.shape.n_params();
        for (a, b) in back.particles.iter().zip(&post.particles) {
            assert_eq!(a[..n], b[..n], "network parameters exactly");
            for (x, y) in a[n..].iter().zip(&b[n..]) {
                assert!((x - y).abs() < 1e-5, "log std {x} vs {y}");
            }
        }
    }

    /// The exported image, run by the core (the firmware's code), predicts what the host posterior does:
    /// the same particle means, the same ensemble mean, epistemic and aleatoric std.
    #[test]
    fn exported_image_predicts_like_the_host_posterior() {
        let shape = MlpShape {
            input_dim: 3,
            hidden: vec![12, 12],
            output_dim: 2,
            activation: Activation::Tanh,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let particles: Vec<Vec<f32>> = (0..4)
            .map(|_| {
                let mut th = vec![0.0; shape.n_params() + 2];
                shape.glorot_init(&mut rng, &mut th[..shape.n_params()]);
                for v in th.iter_mut() {
                    *v += rng.random_range(-0.2f32..0.2);
                }
                th
            })
            .collect();
        let norm = NormStats::from_slices(
            &[0.5, -1.0, 2.0],
            &[2.0, 0.5, 1.5],
            &[3.0, -2.0],
            &[0.7, 4.0],
        )
        .unwrap();
        let post = Posterior {
            shape,
            norm,
            target: Target::Absolute,
            particles,
        };
        let bytes = posterior_image(&post).unwrap();
        let image = ModelImage::parse(&bytes).unwrap();
        let ens = Ensemble::<3, 2, 12, 2, 4>::from_image(&image).unwrap();
        let mut scratch = EnsembleScratch::new();
        let mut out = Prediction::default();
        let xs = [0.3f32, -0.7, 1.9];
        ens.predict(&xs, &mut scratch, &mut out);
        let host = post.predict(&xs);
        for (p, m) in host.means.iter().enumerate() {
            for d in 0..2 {
                let (a, b) = (scratch.particles[p][d], m[(d, 0)]);
                assert!(
                    (a - b).abs() <= 1e-5 * (1.0 + b.abs()),
                    "particle {p} output {d}: {a} vs {b}"
                );
            }
        }
        for d in 0..2 {
            let mean: f32 = host.means.iter().map(|m| m[(d, 0)]).sum::<f32>() / 4.0;
            assert!((out.mean[d] - mean).abs() < 1e-4);
            let ms: f32 = host
                .stds
                .iter()
                .map(|s| (s[d] / post.norm.output_std[d]).powi(2))
                .sum::<f32>()
                / 4.0;
            let ale = post.norm.output_std[d] * ms.sqrt();
            assert!((out.aleatoric_std.unwrap()[d] - ale).abs() < 1e-4 * ale);
        }
    }

    #[test]
    fn unequal_widths_are_refused() {
        let shape = MlpShape {
            input_dim: 1,
            hidden: vec![4, 5],
            output_dim: 1,
            activation: Activation::Relu,
        };
        let post = Posterior {
            particles: vec![vec![0.0; shape.n_params() + 1]],
            shape,
            norm: NormStats::identity(1, 1),
            target: Target::Absolute,
        };
        assert!(
            posterior_image(&post)
                .unwrap_err()
                .to_string()
                .contains("one width")
        );
    }

    #[test]
    fn the_cars_grbal_step_is_the_hosts_sgd_step() {
        use crate::grbal::GrbalModel;
        use crate::numerics::net::{Tape, backward, forward};
        use nalgebra::DMatrix;
        use pacoh_core::link::log::{Recent, Transition};
        use rand::{Rng, SeedableRng};
        for act in [pacoh_core::Activation::Relu, pacoh_core::Activation::Tanh] {
            let shape = MlpShape {
                input_dim: 8,
                hidden: vec![32, 32],
                output_dim: 6,
                activation: act,
            };
            let mut rng = rand::rngs::StdRng::seed_from_u64(3);
            let mut params = vec![0.0f32; shape.n_params()];
            shape.glorot_init(&mut rng, &mut params);
            // Non-zero biases, so that the update of every parameter is exercised.
            for p in params.iter_mut() {
                *p += rng.random_range(-0.05..0.05);
            }
            let norm = pacoh_core::NormStats::from_slices(
                &[0.1, -0.2, 0.3, 0.5, 0.0, 0.0, 0.1, -0.1],
                &[1.0, 1.2, 1.5, 1.0, 0.5, 2.0, 0.6, 0.6],
                &[0.01, 0.0, -0.02, 0.0, 0.01, 0.0],
                &[0.05, 0.05, 0.1, 0.2, 0.1, 0.3],
            )
            .unwrap();
            let m = GrbalModel {
                shape: shape.clone(),
                norm: norm.clone(),
                params: params.clone(),
                inner_lr: 0.003,
                window: 32,
            };
            let bytes = grbal_image(&m).unwrap();
            let image = pacoh_core::ModelImage::parse(&bytes).unwrap();
            // 40 records: the window is the last 32.
            let records: Vec<Transition> = (0..40)
                .map(|k| {
                    let obs: Vec<f32> = (0..6).map(|_| rng.random_range(-1.0..1.0)).collect();
                    let a: Vec<f32> = (0..2).map(|_| rng.random_range(-1.0..1.0)).collect();
                    let next: Vec<f32> = obs
                        .iter()
                        .map(|o| o + rng.random_range(-0.2..0.2))
                        .collect();
                    Transition::new(0, k, &obs, &a, &next, false).unwrap()
                })
                .collect();
            let mut storage = vec![0.0f32; pacoh_core::device::grbal::grbal_storage_len(32, 32)];
            let (adapted, n) = pacoh_core::device::grbal::adapt_car::<32>(
                &image,
                Recent::new(&records, &[]),
                &mut storage,
            )
            .unwrap();
            assert_eq!(n, 32);
            let mut core = Vec::new();
            from_image_layout(&shape, adapted, &mut core);
            // The host: θ − α ∇L with the batched forward and backward, in the training layout.
            let window = &records[8..];
            let x = DMatrix::from_fn(8, 32, |r, c| {
                let t = &window[c];
                let v = if r < 6 { t.obs[r] } else { t.action[r - 6] };
                (v - norm.input_mean[r]) / norm.input_std[r]
            });
            let y = DMatrix::from_fn(6, 32, |r, c| {
                let t = &window[c];
                (t.next_obs[r] - t.obs[r] - norm.output_mean[r]) / norm.output_std[r]
            });
            let mut tape = Tape::default();
            forward(&shape, &params, &x, &mut tape);
            let d_out = (tape.output() - &y) * (2.0 / (32.0 * 6.0));
            let mut grad = vec![0.0f32; params.len()];
            backward(&shape, &params, &x, &mut tape, &d_out, &mut grad);
            let host: Vec<f32> = params
                .iter()
                .zip(&grad)
                .map(|(p, g)| p - 0.003 * g)
                .collect();
            // … and what the host agent runs, `GrbalModel::adapt` on the window's rows in data units
            let inputs: Vec<f32> = window
                .iter()
                .flat_map(|t| t.obs.iter().chain(t.action.iter()).copied())
                .collect();
            let deltas: Vec<f32> = window
                .iter()
                .flat_map(|t| t.next_obs.iter().zip(t.obs.iter()).map(|(n, o)| n - o))
                .collect();
            let mut work = crate::grbal::Adaptation::default();
            let mut adapted = vec![0.0f32; params.len()];
            m.adapt(&inputs, &deltas, &mut work, &mut adapted);
            for (a, h) in adapted.iter().zip(&host) {
                assert!((a - h).abs() <= 1e-6 * h.abs().max(1e-2), "{a} vs {h}");
            }
            let moved = params.iter().zip(&host).filter(|(a, b)| a != b).count();
            assert!(moved > params.len() / 2, "{moved} parameters moved");
            for (i, (c, h)) in core.iter().zip(&host).enumerate() {
                assert!(
                    (c - h).abs() <= 1e-5 * h.abs().max(1e-2),
                    "{act:?} parameter {i}: car {c}, host {h}"
                );
            }
        }
    }
}
