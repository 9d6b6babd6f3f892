//! Shared helpers of the image tests: valid images and hand-assembled ones.
#![allow(dead_code)]

use pacoh_core::device::presets::PRESETS;
use pacoh_core::{Activation, Arch, ImageContents, NormStats, Target};
use pacoh_core::{
    image::format::{ActorContents, HeaderV1, IMAGE_CRC, Preamble, SectionEntry},
    model::actor::ActorArch,
};

/// A small valid architecture (fast to fuzz).
pub fn small_arch() -> Arch {
    Arch {
        input_dim: 3,
        output_dim: 2,
        width: 5,
        depth: 2,
        activation: Activation::Tanh,
        particles: 3,
        target: Target::Delta,
    }
}

/// Deterministic weights.
pub fn weights(n: usize) -> Vec<f32> {
    (0..n)
        .map(|i| ((i * 37 % 101) as f32 - 50.0) / 100.0)
        .collect()
}

/// A valid image for `arch`, optionally with an aleatoric section.
pub fn valid_image(arch: &Arch, aleatoric: bool) -> Vec<u8> {
    let w = weights(usize::from(arch.particles) * arch.params_per_particle());
    let norm = NormStats::identity(arch.input_dim.into(), arch.output_dim.into());
    let ale = vec![0.5f32; usize::from(arch.particles) * usize::from(arch.output_dim)];
    let c = ImageContents {
        arch,
        norm: &norm,
        weights: &w,
        aleatoric_std: aleatoric.then_some(&ale[..]),
        actor: None,
        grbal: None,
        quant: None,
        target: None,
    };
    let mut buf = vec![0u8; c.encoded_len().unwrap()];
    let n = c.encode(&mut buf).unwrap();
    assert_eq!(n, buf.len());
    buf
}

/// The car 2×32 preset.
pub fn car_arch() -> Arch {
    PRESETS[0].arch(Activation::Relu)
}

/// Assembles an image by hand: preamble, header, padding, payload, CRC (correct unless `bad_crc`).
pub fn assemble<H: serde::Serialize>(
    pre: &Preamble,
    header: &H,
    payload: &[u8],
    bad_crc: bool,
) -> Vec<u8> {
    let mut buf = vec![0u8; 4096];
    let n = postcard::to_slice(pre, &mut buf).unwrap().len();
    let m = postcard::to_slice(header, &mut buf[n..]).unwrap().len();
    let mut out = buf[..n + m].to_vec();
    while !out.len().is_multiple_of(4) {
        out.push(0);
    }
    out.extend_from_slice(payload);
    let crc = IMAGE_CRC.checksum(&out) ^ u32::from(bad_crc);
    out.extend_from_slice(&crc.to_le_bytes());
    out
}

/// The actor of [`small_arch`]'s model: 2 → 4 (×1, relu) → 1.
pub fn small_actor() -> ActorArch {
    ActorArch {
        state_dim: 2,
        action_dim: 1,
        width: 4,
        depth: 1,
        activation: Activation::Relu,
    }
}

/// A valid version-2 image: `valid_image(small_arch, aleatoric)` plus [`small_actor`] with bounds [−1, 2].
pub fn valid_actor_image(aleatoric: bool) -> Vec<u8> {
    let arch = small_arch();
    let actor = small_actor();
    let w = weights(usize::from(arch.particles) * arch.params_per_particle());
    let aw = weights(actor.params());
    let norm = NormStats::identity(arch.input_dim.into(), arch.output_dim.into());
    let ale = vec![0.5f32; usize::from(arch.particles) * usize::from(arch.output_dim)];
    let c = ImageContents {
        arch: &arch,
        norm: &norm,
        weights: &w,
        aleatoric_std: aleatoric.then_some(&ale[..]),
        actor: Some(ActorContents {
            arch: &actor,
            weights: &aw,
            low: &[-1.0],
            high: &[2.0],
        }),
        grbal: None,
        quant: None,
        target: None,
    };
    let mut buf = vec![0u8; c.encoded_len().unwrap()];
    let n = c.encode(&mut buf).unwrap();
    assert_eq!(n, buf.len());
    buf
}

/// Recomputes the CRC of an image of unchanged length in place.
pub fn fix_crc(image: &mut [u8]) {
    let n = image.len();
    let crc = IMAGE_CRC.checksum(&image[..n - 4]);
    image[n - 4..].copy_from_slice(&crc.to_le_bytes());
}

/// The v1 preamble.
pub fn pre() -> Preamble {
    Preamble {
        magic: *b"PCOH",
        version: 1,
    }
}

/// A header for `arch` with identity normalisation and the given sections.
pub fn header(arch: Arch, sections: &[(u16, usize)]) -> HeaderV1 {
    HeaderV1 {
        arch,
        norm: NormStats::identity(arch.input_dim.into(), arch.output_dim.into()),
        sections: sections
            .iter()
            .map(|&(kind, len)| SectionEntry {
                kind,
                len: len as u32,
            })
            .collect(),
    }
}

/// `n` little-endian copies of `v`.
pub fn floats(n: usize, v: f32) -> Vec<u8> {
    std::iter::repeat_n(v.to_le_bytes(), n).flatten().collect()
}

/// A valid GrBAL image (version 3) for `arch` with one particle, step size `inner_lr` and window `window`.
pub fn valid_grbal_image(arch: &Arch, inner_lr: f32, window: u32) -> Vec<u8> {
    let arch = Arch {
        particles: 1,
        ..*arch
    };
    let w = weights(arch.params_per_particle());
    let norm = NormStats::identity(arch.input_dim.into(), arch.output_dim.into());
    let c = ImageContents {
        arch: &arch,
        norm: &norm,
        weights: &w,
        aleatoric_std: None,
        actor: None,
        grbal: Some(pacoh_core::image::format::GrbalSpec { inner_lr, window }),
        quant: None,
        target: None,
    };
    let mut buf = vec![0u8; c.encoded_len().unwrap()];
    let n = c.encode(&mut buf).unwrap();
    assert_eq!(n, buf.len());
    buf
}

/// The bytes of a GrBAL section: α, then M.
pub fn grbal_section(inner_lr: f32, window: u32) -> Vec<u8> {
    let mut b = inner_lr.to_le_bytes().to_vec();
    b.extend_from_slice(&window.to_le_bytes());
    b
}
