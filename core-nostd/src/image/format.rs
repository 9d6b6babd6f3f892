//! The model-image format, versions 1 to 4: how trained weights travel from the host to the car.
//!
//! ```text
//! offset  what
//! 0       postcard Preamble { magic: [u8; 4] = b"PCOH", version: u16 (varint) = 1, 2, 3 or 4 }
//! …       postcard HeaderV1 { arch: Arch, norm: NormStats, sections: Vec<SectionEntry, 8> }   (versions 1, 3, 4)
//!      or postcard HeaderV2 { arch, norm, actor: ActorArch, sections }                             (version 2)
//! …       0–3 zero bytes so that the payload starts at a multiple of 4 from the image start
//! …       payload: the sections' bytes, back to back, in header order
//! end−4   CRC-32C (Castagnoli, `crc::CRC_32_ISCSI`) of every byte before it, little-endian
//! ```
//!
//! Section kinds of version 1 ([`SectionEntry::kind`], byte length in [`SectionEntry::len`]):
//! - [`SECTION_ENSEMBLE`] (required): `particles × params_per_particle` little-endian `f32`, each particle laid
//!   out as described in [`crate::model::mlp`] (column-major weights, then biases, layer by layer).
//! - [`SECTION_ALEATORIC`] (optional): `particles × output_dim` little-endian `f32`, each particle's learned
//!   likelihood std in normalised output units (> 0).
//!
//!
//! Version 2 is version 1 plus a SAC actor (the policy the car runs instead of planning, the PACOH-RL paper §IV): the
//! header's [`ActorArch`] and one more, required, section:
//! - [`SECTION_ACTOR`]: the actor network `state_dim → width (×depth) → action_dim` in the layout of
//!   [`crate::model::mlp`], then the `action_dim` lower and the `action_dim` upper action bounds (`low < high`), all
//!   little-endian `f32`. The actor reads the observation standardised by the state part of the header's
//!   input normalisation, and its action is `mid + half·tanh(u)` with `mid = (high + low)/2`,
//!   `half = (high − low)/2` ([`crate::model::actor`]).
//!
//! The actor belongs to the image's dynamics model: the ensemble must be a delta-state model whose state is the
//! actor's input and whose remaining inputs are the actor's actions ([`ImageError::InvalidActor`] otherwise).
//! The encoder writes version 1 whenever there is no actor, so that planning images stay readable by older
//! firmware; a version-1 decoder refuses a version-2 image cleanly ([`ImageError::UnsupportedVersion`]), and
//! this decoder refuses an actor section inside a version-1 image ([`ImageError::UnsupportedSection`]). Any
//! other kind is refused with [`ImageError::UnsupportedSection`].
//!
//! Version 3 is a GrBAL image ("Learning to Adapt in Dynamic, Real-World Environments through
//! Meta-Reinforcement Learning", Nagabandi et al., ICLR 2019): the meta-learned network θ as an ensemble of
//! exactly one particle, adapted on the car before every control step ([`crate::model::adapt`]), with
//! version 1's header and one more, required, section:
//! - [`SECTION_GRBAL`]: 8 bytes, the inner step size α (little-endian `f32`, finite and > 0) and the
//!   adaptation window M (little-endian `u32`, 1 ≤ M ≤ [`MAX_GRBAL_WINDOW`]) ([`GrbalSpec`]).
//!
//! A GrBAL image carries no actor. Version-1 and version-2 decoders refuse it cleanly
//! ([`ImageError::UnsupportedVersion`]), this decoder refuses a GrBAL section in any other version
//! ([`ImageError::UnsupportedSection`]) and a version-3 image whose ensemble is not one particle or whose α
//! or M is out of range ([`ImageError::InvalidGrbal`]). Whether the car's log ring holds M transitions is
//! the firmware's check ([`crate::device::firmware`]), not the format's.
//!
//! Version 4 is version 1 plus the ensemble's 16-bit integer copy, which the car plans on with its DSP
//! multiply-adds ([`crate::model::quant`]), as one more, required, section:
//! - [`SECTION_QUANT`]: `particles` encodings of [`crate::model::quant::net_len`] bytes back to back, in the
//!   layout of [`crate::model::quant`]; each is checked ([`crate::model::quant::check_net`]: the overflow bound
//!   of every row against its input range, bias bounds, multipliers, scales), so that no image can make an
//!   accumulator wrap ([`ImageError::InvalidQuant`], naming the particle, otherwise).
//!
//! A version-4 image is a ReLU ensemble without actor or GrBAL section; versions 1 to 3 decoders refuse it
//! cleanly ([`ImageError::UnsupportedVersion`]), and this decoder refuses the integer section in any other
//! version ([`ImageError::UnsupportedSection`]). The `f32` section stays: the host tools, the `f32` planner
//! and the accuracy comparison read it.
//!
//! Any version may carry, once, [`SECTION_TARGET`]: 4 bytes, the non-zero code of the microcontroller whose
//! planning preset the image is meant for (`crate::device::presets::McuTarget::code`); a firmware built for
//! another target refuses the image (`crate::device::firmware::TARGET_CODE`). Decoders from before it refuse
//! it as an [`ImageError::UnsupportedSection`].
//!
//! Decoding ([`ModelImage::parse`], [`ModelImage::parse_prefix`] for flash slots with erased bytes after the
//! image) checks, in this order: magic, version, header, lengths, CRC, architecture, normalisation, sections,
//! and finally that every number is finite. It borrows the payload: weights are read in place afterwards.
//! It never panics, whatever the bytes (property-tested and fuzzed).

use crc::{CRC_32_ISCSI, Crc};
use serde::{Deserialize, Serialize};

use crate::image::error::ImageError;
use crate::model::actor::ActorArch;
use crate::model::arch::Arch;
use crate::model::norm::NormStats;
use crate::model::weights::F32Slice;

/// The four magic bytes every image starts with.
pub const MAGIC: [u8; 4] = *b"PCOH";
/// The format version of images with a SAC actor.
pub const FORMAT_VERSION: u16 = 2;
/// The format version of GrBAL images (one network, adapted on the car).
pub const FORMAT_VERSION_GRBAL: u16 = 3;
/// The format version of images without an actor (what planning-only firmware reads).
pub const FORMAT_VERSION_V1: u16 = 1;
/// The format version of images that carry the ensemble's 16-bit integer copy as well.
pub const FORMAT_VERSION_QUANT: u16 = 4;
/// Section kind: the ensemble's weights.
pub const SECTION_ENSEMBLE: u16 = 1;
/// Section kind: per-particle aleatoric std.
pub const SECTION_ALEATORIC: u16 = 2;
/// Section kind: the SAC actor (version 2 only).
pub const SECTION_ACTOR: u16 = 3;
/// Section kind: GrBAL's step size and window (version 3 only).
pub const SECTION_GRBAL: u16 = 4;
/// Section kind: the ensemble's 16-bit integer copy (version 4 only).
pub const SECTION_QUANT: u16 = 5;
/// Section kind: the microcontroller target whose planning preset the image is meant for (any version;
/// optional): 4 bytes, a non-zero little-endian `u32` code (`crate::device::presets::McuTarget::code`).
pub const SECTION_TARGET: u16 = 6;
/// Largest adaptation window a GrBAL image may declare (a bound of the format; a car holds fewer).
pub const MAX_GRBAL_WINDOW: u32 = 1 << 16;
/// Most sections a header may list.
pub const MAX_SECTIONS: usize = 8;
/// An upper bound of the encoded preamble + header length (used to size encoder buffers).
pub const MAX_HEADER_LEN: usize = 1536;

/// The CRC used by images (CRC-32C; its check value for `b"123456789"` is `0xe3069283`).
pub const IMAGE_CRC: Crc<u32> = Crc::<u32>::new(&CRC_32_ISCSI);

/// First postcard record of every image, whatever its version.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Preamble {
    /// Always [`MAGIC`].
    pub magic: [u8; 4],
    /// Format version of what follows.
    pub version: u16,
}

/// One entry of the header's section table.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct SectionEntry {
    /// Section kind (`SECTION_*`).
    pub kind: u16,
    /// Length in bytes.
    pub len: u32,
}

/// The version-1 header.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HeaderV1 {
    /// Architecture of every particle.
    pub arch: Arch,
    /// Input/output standardisation.
    pub norm: NormStats,
    /// Sections of the payload, in payload order.
    pub sections: heapless::Vec<SectionEntry, MAX_SECTIONS>,
}

/// What the image format adds to the model layer's actor architecture.
impl ActorArch {
    /// Values of the actor section: the parameters, then the lower and the upper bounds.
    pub fn section_values(&self) -> usize {
        self.params() + 2 * usize::from(self.action_dim)
    }

    /// Checks the sizes and that the actor fits the dynamics model `model` (see the module docs).
    pub fn validate_for(&self, model: &Arch) -> Result<(), ImageError> {
        let in_range = |v: usize, max: usize| (1..=max).contains(&v);
        let fits = in_range(self.width.into(), crate::model::arch::MAX_WIDTH)
            && in_range(self.depth.into(), crate::model::arch::MAX_DEPTH)
            && self.state_dim >= 1
            && self.action_dim >= 1
            && model.target == crate::model::arch::Target::Delta
            && self.state_dim == model.output_dim
            && usize::from(self.state_dim) + usize::from(self.action_dim)
                == usize::from(model.input_dim);
        if fits {
            Ok(())
        } else {
            Err(ImageError::InvalidActor)
        }
    }
}

/// The version-2 header: version 1's fields and the actor's architecture.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HeaderV2 {
    /// Architecture of every particle.
    pub arch: Arch,
    /// Input/output standardisation.
    pub norm: NormStats,
    /// The actor's architecture.
    pub actor: ActorArch,
    /// Sections of the payload, in payload order.
    pub sections: heapless::Vec<SectionEntry, MAX_SECTIONS>,
}

/// GrBAL's run-time adaptation as a version-3 image declares it: before every control step, one SGD step
/// of size `inner_lr` on the last `window` transitions of the episode ([`crate::model::adapt`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GrbalSpec {
    /// The inner step size α (finite, > 0).
    pub inner_lr: f32,
    /// The adaptation window M (1 ≤ M ≤ [`MAX_GRBAL_WINDOW`]).
    pub window: u32,
}

impl GrbalSpec {
    /// Checks the ranges of the module docs ([`ImageError::InvalidGrbal`] otherwise).
    pub fn validate(&self) -> Result<(), ImageError> {
        let ok = self.inner_lr.is_finite()
            && self.inner_lr > 0.0
            && (1..=MAX_GRBAL_WINDOW).contains(&self.window);
        if ok {
            Ok(())
        } else {
            Err(ImageError::InvalidGrbal)
        }
    }

    fn from_section(data: &[u8]) -> Result<Self, ImageError> {
        let (Some(lr), Some(window)) = (
            data.first_chunk::<4>(),
            data.get(4..).and_then(<[u8]>::first_chunk::<4>),
        ) else {
            return Err(ImageError::SizeMismatch);
        };
        let spec = Self {
            inner_lr: f32::from_le_bytes(*lr),
            window: u32::from_le_bytes(*window),
        };
        spec.validate()?;
        Ok(spec)
    }
}

/// A validated actor section, borrowing the image's payload.
#[derive(Clone, Copy, Debug)]
pub struct ActorView<'a> {
    /// Its architecture.
    pub arch: ActorArch,
    /// Network parameters (layout of [`crate::model::mlp`]).
    pub weights: F32Slice<'a>,
    /// Lower action bounds.
    pub low: F32Slice<'a>,
    /// Upper action bounds.
    pub high: F32Slice<'a>,
}

/// A validated image borrowing its payload.
#[derive(Clone, Debug)]
pub struct ModelImage<'a> {
    header: HeaderV1,
    ensemble: F32Slice<'a>,
    aleatoric: Option<F32Slice<'a>>,
    actor: Option<ActorView<'a>>,
    grbal: Option<GrbalSpec>,
    quant: Option<&'a [u8]>,
    target: Option<u32>,
    payload_offset: usize,
    total_len: usize,
    crc: u32,
}

fn map_postcard(e: postcard::Error, available: usize) -> ImageError {
    match e {
        postcard::Error::DeserializeUnexpectedEnd => ImageError::Truncated {
            needed: available + 1,
            available,
        },
        _ => ImageError::MalformedHeader,
    }
}

fn padding(offset: usize) -> usize {
    (4 - offset % 4) % 4
}

impl<'a> ModelImage<'a> {
    /// Decodes and validates an image that fills `bytes` exactly.
    pub fn parse(bytes: &'a [u8]) -> Result<Self, ImageError> {
        let image = Self::parse_prefix(bytes)?;
        match bytes.len() - image.total_len {
            0 => Ok(image),
            extra => Err(ImageError::TrailingBytes { extra }),
        }
    }

    /// Decodes and validates the image at the start of `bytes`, ignoring whatever follows it (a flash slot
    /// is larger than the image it holds). [`ModelImage::total_len`] says where the image ends.
    pub fn parse_prefix(bytes: &'a [u8]) -> Result<Self, ImageError> {
        let (header, version, actor_arch, header_end) = read_header(bytes)?;
        let (body, payload_offset, total_len, crc) = frame(bytes, &header, header_end)?;
        let arch = header.arch;
        arch.validate().map_err(ImageError::InvalidArch)?;
        header
            .norm
            .validate(arch.input_dim.into(), arch.output_dim.into())
            .map_err(ImageError::InvalidNormalization)?;
        if let Some(actor) = &actor_arch {
            actor.validate_for(&arch)?;
        }
        let payload = body.get(payload_offset..).unwrap_or(&[]);
        let sections = read_sections(&header, version, actor_arch.as_ref(), payload)?;
        let (ensemble, aleatoric, actor) = (sections.ensemble, sections.aleatoric, sections.actor);
        let ensemble = ensemble.ok_or(ImageError::MissingSection {
            kind: SECTION_ENSEMBLE,
        })?;
        let grbal = match (version, sections.grbal) {
            (FORMAT_VERSION_GRBAL, None) => {
                return Err(ImageError::MissingSection {
                    kind: SECTION_GRBAL,
                });
            }
            (_, g) => g,
        };
        if grbal.is_some() && arch.particles != 1 {
            return Err(ImageError::InvalidGrbal);
        }
        let quant = match (version, sections.quant) {
            (FORMAT_VERSION_QUANT, None) => {
                return Err(ImageError::MissingSection {
                    kind: SECTION_QUANT,
                });
            }
            (_, q) => q,
        };
        if let Some(index) = aleatoric.and_then(|a| a.iter().position(|v| v <= 0.0)) {
            return Err(ImageError::NonPositiveStd { index });
        }
        let actor = match (actor_arch, actor) {
            (None, _) => None,
            (Some(_), None) => {
                return Err(ImageError::MissingSection {
                    kind: SECTION_ACTOR,
                });
            }
            (Some(a), Some(values)) => Some(ActorView::split(a, values)?),
        };
        Ok(Self {
            header,
            ensemble,
            aleatoric,
            actor,
            grbal,
            quant,
            target: sections.target,
            payload_offset,
            total_len,
            crc,
        })
    }

    /// [`ModelImage::parse_prefix`], then refuse any architecture other than `expected`: for a GrBAL image
    /// (one network), `expected` with one particle, since a firmware built for an ensemble of networks of
    /// that shape adapts and plans on one of them.
    pub fn parse_for(bytes: &'a [u8], expected: &Arch) -> Result<Self, ImageError> {
        let image = Self::parse_prefix(bytes)?;
        let expected = match image.grbal {
            Some(_) => Arch {
                particles: 1,
                ..*expected
            },
            None => *expected,
        };
        if *image.arch() != expected {
            return Err(ImageError::ArchMismatch {
                expected,
                found: *image.arch(),
            });
        }
        Ok(image)
    }

    /// The decoded header.
    pub fn header(&self) -> &HeaderV1 {
        &self.header
    }

    /// The declared architecture.
    pub fn arch(&self) -> &Arch {
        &self.header.arch
    }

    /// The normalisation statistics.
    pub fn norm(&self) -> &NormStats {
        &self.header.norm
    }

    /// All particles' parameters, in place.
    pub fn ensemble_weights(&self) -> F32Slice<'a> {
        self.ensemble
    }

    /// Per-particle aleatoric std, if present.
    pub fn aleatoric_std(&self) -> Option<F32Slice<'a>> {
        self.aleatoric
    }

    /// The SAC actor, if the image carries one (version 2).
    pub fn actor(&self) -> Option<ActorView<'a>> {
        self.actor
    }

    /// GrBAL's adaptation, if this is a GrBAL image (version 3).
    pub fn grbal(&self) -> Option<GrbalSpec> {
        self.grbal
    }

    /// The ensemble's 16-bit integer copy, if the image carries one (version 4): `particles` encodings of
    /// [`crate::model::quant::net_len`] bytes back to back, each checked ([`crate::model::quant::check_net`]).
    pub fn quant(&self) -> Option<&'a [u8]> {
        self.quant
    }

    /// The code of the microcontroller target the image is meant for, if it names one
    /// ([`SECTION_TARGET`]); a firmware built for another refuses it.
    pub fn target(&self) -> Option<u32> {
        self.target
    }

    /// The format version the image was written in.
    pub fn version(&self) -> u16 {
        version_of(
            self.actor.is_some(),
            self.grbal.is_some(),
            self.quant.is_some(),
        )
    }

    /// Offset of the payload from the image start (a multiple of 4).
    pub fn payload_offset(&self) -> usize {
        self.payload_offset
    }

    /// Length of the whole image in bytes, CRC included.
    pub fn total_len(&self) -> usize {
        self.total_len
    }

    /// The (verified) CRC-32C.
    pub fn crc(&self) -> u32 {
        self.crc
    }
}

impl<'a> ActorView<'a> {
    /// Splits the section's values into weights and bounds and checks `low < high`.
    fn split(arch: ActorArch, values: F32Slice<'a>) -> Result<Self, ImageError> {
        let a = usize::from(arch.action_dim);
        let (weights, bounds) = values
            .split_at(arch.params())
            .ok_or(ImageError::SizeMismatch)?;
        let (low, high) = bounds.split_at(a).ok_or(ImageError::SizeMismatch)?;
        let usable = |(l, h): (f32, f32)| {
            let (mid, half) = crate::model::actor::bounds_to_mid_half(l, h);
            l < h && mid.is_finite() && half.is_finite()
        };
        if !low.iter().zip(high.iter()).all(usable) {
            return Err(ImageError::InvalidActor);
        }
        Ok(Self {
            arch,
            weights,
            low,
            high,
        })
    }
}

/// The actor part of an image to be written.
#[derive(Clone, Copy, Debug)]
pub struct ActorContents<'w> {
    /// Its architecture.
    pub arch: &'w ActorArch,
    /// Network parameters (layout of [`crate::model::mlp`]).
    pub weights: &'w [f32],
    /// Lower action bounds (`action_dim` values).
    pub low: &'w [f32],
    /// Upper action bounds (`action_dim` values).
    pub high: &'w [f32],
}

/// What an image to be written contains.
#[derive(Clone, Copy, Debug)]
pub struct ImageContents<'w> {
    /// Architecture of every particle.
    pub arch: &'w Arch,
    /// Input/output standardisation.
    pub norm: &'w NormStats,
    /// All particles' parameters, particle after particle (layout in [`crate::model::mlp`]).
    pub weights: &'w [f32],
    /// Per-particle aleatoric std (`particles × output_dim`, normalised units), if any.
    pub aleatoric_std: Option<&'w [f32]>,
    /// The SAC actor, if any (the image is then written in version 2).
    pub actor: Option<ActorContents<'w>>,
    /// GrBAL's adaptation, if this is a GrBAL image (version 3: one particle, no actor).
    pub grbal: Option<GrbalSpec>,
    /// The ensemble's 16-bit integer copy ([`crate::model::quant`], `particles` encodings back to back),
    /// if any (the image is then written in version 4: ReLU, no actor, no GrBAL section).
    pub quant: Option<&'w [u8]>,
    /// The code of the microcontroller target the image is meant for ([`SECTION_TARGET`], non-zero), if
    /// any.
    pub target: Option<u32>,
}

/// The lowest format version that holds an actor (`actor`), a GrBAL section (`grbal`) or an integer copy
/// (`quant`; the encoder refuses it beside the other two).
fn version_of(actor: bool, grbal: bool, quant: bool) -> u16 {
    match (actor, grbal, quant) {
        (_, true, _) => FORMAT_VERSION_GRBAL,
        (true, false, _) => FORMAT_VERSION,
        (false, false, true) => FORMAT_VERSION_QUANT,
        (false, false, false) => FORMAT_VERSION_V1,
    }
}

impl ImageContents<'_> {
    fn header(&self) -> Result<HeaderV1, ImageError> {
        let bytes = |n: usize| u32::try_from(n * 4).map_err(|_| ImageError::SizeMismatch);
        let mut sections = heapless::Vec::new();
        let mut push = |kind, n| {
            sections
                .push(SectionEntry {
                    kind,
                    len: bytes(n)?,
                })
                .map_err(|_| ImageError::SizeMismatch)
        };
        push(SECTION_ENSEMBLE, self.weights.len())?;
        if let Some(a) = self.aleatoric_std {
            push(SECTION_ALEATORIC, a.len())?;
        }
        if let Some(a) = &self.actor {
            let n = usize::from(a.arch.action_dim);
            if a.weights.len() != a.arch.params() || a.low.len() != n || a.high.len() != n {
                return Err(ImageError::SizeMismatch);
            }
            push(SECTION_ACTOR, a.weights.len() + a.low.len() + a.high.len())?;
        }
        if let Some(g) = &self.grbal {
            if self.actor.is_some() || self.arch.particles != 1 {
                return Err(ImageError::InvalidGrbal);
            }
            g.validate()?;
            push(SECTION_GRBAL, GRBAL_VALUES)?;
        }
        if let Some(q) = self.quant {
            if self.actor.is_some() || self.grbal.is_some() {
                return Err(ImageError::UnsupportedSection {
                    kind: SECTION_QUANT,
                });
            }
            if q.len() % 4 != 0 {
                return Err(ImageError::SizeMismatch);
            }
            push(SECTION_QUANT, q.len() / 4)?;
        }
        if let Some(t) = self.target {
            if t == 0 {
                return Err(ImageError::SizeMismatch);
            }
            push(SECTION_TARGET, 1)?;
        }
        Ok(HeaderV1 {
            arch: *self.arch,
            norm: self.norm.clone(),
            sections,
        })
    }

    /// Writes preamble and header into `head`; returns their length.
    fn encode_header(&self, head: &mut [u8; MAX_HEADER_LEN]) -> Result<usize, ImageError> {
        let header = self.header()?;
        let pre = Preamble {
            magic: MAGIC,
            version: version_of(
                self.actor.is_some(),
                self.grbal.is_some(),
                self.quant.is_some(),
            ),
        };
        let n_pre = postcard::to_slice(&pre, head)
            .map_err(|_| ImageError::MalformedHeader)?
            .len();
        let rest = head.get_mut(n_pre..).unwrap_or(&mut []);
        let n_head = match &self.actor {
            None => postcard::to_slice(&header, rest),
            Some(a) => postcard::to_slice(
                &HeaderV2 {
                    arch: header.arch,
                    norm: header.norm,
                    actor: *a.arch,
                    sections: header.sections,
                },
                rest,
            ),
        }
        .map_err(|_| ImageError::MalformedHeader)?
        .len();
        Ok(n_pre + n_head)
    }

    fn value_count(&self) -> usize {
        self.weights.len()
            + self.aleatoric_std.map_or(0, <[f32]>::len)
            + self
                .actor
                .map_or(0, |a| a.weights.len() + a.low.len() + a.high.len())
            + self.grbal.map_or(0, |_| GRBAL_VALUES)
            + self.quant.map_or(0, |q| q.len() / 4)
            + usize::from(self.target.is_some())
    }

    /// Length of the encoded image in bytes.
    pub fn encoded_len(&self) -> Result<usize, ImageError> {
        let header_end = self.encode_header(&mut [0u8; MAX_HEADER_LEN])?;
        Ok(header_end + padding(header_end) + 4 * self.value_count() + 4)
    }

    /// Writes the image into `out` and returns its length. The written bytes are decoded again before
    /// returning, so the encoder never produces an image the decoder would refuse.
    pub fn encode(&self, out: &mut [u8]) -> Result<usize, ImageError> {
        let mut head = [0u8; MAX_HEADER_LEN];
        let header_end = self.encode_header(&mut head)?;
        let payload_offset = header_end + padding(header_end);
        let total = payload_offset + 4 * self.value_count() + 4;
        let out = out
            .get_mut(..total)
            .ok_or(ImageError::BufferTooSmall { needed: total })?;
        out.fill(0);
        for (dst, src) in out.iter_mut().zip(head.get(..header_end).unwrap_or(&[])) {
            *dst = *src;
        }
        let actor = self
            .actor
            .map_or([&[][..]; 3], |a| [a.weights, a.low, a.high]);
        // The window's `u32` travels as the `f32` of the same bits: the same four little-endian bytes.
        let grbal = self.grbal.map(|g| [g.inner_lr, f32::from_bits(g.window)]);
        let values = self
            .weights
            .iter()
            .chain(self.aleatoric_std.unwrap_or(&[]))
            .chain(actor.into_iter().flatten())
            .chain(grbal.iter().flatten());
        let (_, payload) = out.split_at_mut(payload_offset);
        // The integer copy (version 4, after the ensemble and the aleatoric stds) and the target code travel
        // as their own bytes, after the values.
        let bytes = self
            .quant
            .unwrap_or(&[])
            .as_chunks::<4>()
            .0
            .iter()
            .copied()
            .chain(self.target.map(u32::to_le_bytes));
        let words = values.map(|v| v.to_le_bytes()).chain(bytes);
        for (dst, w) in payload.as_chunks_mut::<4>().0.iter_mut().zip(words) {
            *dst = w;
        }
        let (body, crc_slot) = out.split_at_mut(total - 4);
        let crc = IMAGE_CRC.checksum(body);
        crc_slot.copy_from_slice(&crc.to_le_bytes());
        ModelImage::parse(out)?;
        Ok(total)
    }
}
/// The values of a GrBAL section (α and M, four bytes each).
const GRBAL_VALUES: usize = 2;

/// The magic, the header (version 2's actor architecture apart), the version and where the header ends.
fn read_header(bytes: &[u8]) -> Result<(HeaderV1, u16, Option<ActorArch>, usize), ImageError> {
    let available = bytes.len();
    let Some(magic) = bytes.first_chunk::<4>() else {
        return Err(ImageError::Truncated {
            needed: 4,
            available,
        });
    };
    if *magic != MAGIC {
        return Err(ImageError::BadMagic { found: *magic });
    }
    let (pre, rest) =
        postcard::take_from_bytes::<Preamble>(bytes).map_err(|e| map_postcard(e, available))?;
    let (header, actor_arch, rest) = match pre.version {
        FORMAT_VERSION_V1 | FORMAT_VERSION_GRBAL | FORMAT_VERSION_QUANT => {
            let (h, rest) = postcard::take_from_bytes::<HeaderV1>(rest)
                .map_err(|e| map_postcard(e, available))?;
            (h, None, rest)
        }
        FORMAT_VERSION => {
            let (h, rest) = postcard::take_from_bytes::<HeaderV2>(rest)
                .map_err(|e| map_postcard(e, available))?;
            let v1 = HeaderV1 {
                arch: h.arch,
                norm: h.norm,
                sections: h.sections,
            };
            (v1, Some(h.actor), rest)
        }
        found => return Err(ImageError::UnsupportedVersion { found }),
    };
    Ok((header, pre.version, actor_arch, available - rest.len()))
}

/// The image's frame after a header ending at `header_end`: the bytes the CRC covers, where the payload
/// starts, the total length, and the CRC, checked (zero padding, lengths, CRC-32C).
fn frame<'a>(
    bytes: &'a [u8],
    header: &HeaderV1,
    header_end: usize,
) -> Result<(&'a [u8], usize, usize, u32), ImageError> {
    let available = bytes.len();
    let payload_offset = header_end + padding(header_end);
    let payload_len = header
        .sections
        .iter()
        .try_fold(0usize, |acc, s| acc.checked_add(s.len as usize))
        .ok_or(ImageError::SizeMismatch)?;
    let total_len = payload_offset
        .checked_add(payload_len)
        .and_then(|n| n.checked_add(4))
        .ok_or(ImageError::SizeMismatch)?;
    let (Some(pad), Some(body), Some(crc_bytes)) = (
        bytes.get(header_end..payload_offset),
        bytes.get(..total_len - 4),
        bytes.get(total_len - 4..total_len),
    ) else {
        return Err(ImageError::Truncated {
            needed: total_len,
            available,
        });
    };
    if pad.iter().any(|&b| b != 0) {
        return Err(ImageError::MalformedHeader);
    }
    let stored = u32::from_le_bytes(crc_bytes.try_into().map_err(|_| ImageError::SizeMismatch)?);
    let computed = IMAGE_CRC.checksum(body);
    if stored != computed {
        return Err(ImageError::CrcMismatch { stored, computed });
    }
    Ok((body, payload_offset, total_len, stored))
}

/// The sections an image's table lists, as [`read_sections`] found them.
struct Sections<'a> {
    ensemble: Option<F32Slice<'a>>,
    aleatoric: Option<F32Slice<'a>>,
    actor: Option<F32Slice<'a>>,
    grbal: Option<GrbalSpec>,
    quant: Option<&'a [u8]>,
    target: Option<u32>,
}

/// The sections of the section table, each of its expected size, once each, every value finite (the GrBAL
/// section: α and M in range).
fn read_sections<'a>(
    header: &HeaderV1,
    version: u16,
    actor_arch: Option<&ActorArch>,
    mut payload: &'a [u8],
) -> Result<Sections<'a>, ImageError> {
    let arch = header.arch;
    let mut ensemble = None;
    let mut aleatoric = None;
    let mut actor = None;
    let mut grbal = None;
    let mut quant = None;
    let mut target = None;
    for s in &header.sections {
        let (data, tail) = payload
            .split_at_checked(s.len as usize)
            .ok_or(ImageError::SizeMismatch)?;
        payload = tail;
        if s.kind == SECTION_GRBAL {
            if version != FORMAT_VERSION_GRBAL {
                return Err(ImageError::UnsupportedSection { kind: s.kind });
            }
            if grbal.is_some() {
                return Err(ImageError::DuplicateSection { kind: s.kind });
            }
            if data.len() != GRBAL_VALUES * 4 {
                return Err(ImageError::SizeMismatch);
            }
            grbal = Some(GrbalSpec::from_section(data)?);
            continue;
        }
        if s.kind == SECTION_QUANT {
            if version != FORMAT_VERSION_QUANT {
                return Err(ImageError::UnsupportedSection { kind: s.kind });
            }
            if quant.is_some() {
                return Err(ImageError::DuplicateSection { kind: s.kind });
            }
            quant = Some(check_quant(&arch, data)?);
            continue;
        }
        if s.kind == SECTION_TARGET {
            if target.is_some() {
                return Err(ImageError::DuplicateSection { kind: s.kind });
            }
            let code = data
                .first_chunk::<4>()
                .filter(|_| data.len() == 4)
                .map(|b| u32::from_le_bytes(*b))
                .filter(|&c| c != 0)
                .ok_or(ImageError::SizeMismatch)?;
            target = Some(code);
            continue;
        }
        let (slot, expected_values) = match s.kind {
            SECTION_ENSEMBLE => (
                &mut ensemble,
                usize::from(arch.particles) * arch.params_per_particle(),
            ),
            SECTION_ALEATORIC => (
                &mut aleatoric,
                usize::from(arch.particles) * usize::from(arch.output_dim),
            ),
            SECTION_ACTOR => match actor_arch {
                Some(a) => (&mut actor, a.section_values()),
                None => return Err(ImageError::UnsupportedSection { kind: s.kind }),
            },
            kind => return Err(ImageError::UnsupportedSection { kind }),
        };
        if slot.is_some() {
            return Err(ImageError::DuplicateSection { kind: s.kind });
        }
        if data.len() != expected_values * 4 {
            return Err(ImageError::SizeMismatch);
        }
        let view = F32Slice::new(data);
        if let Some(index) = view.iter().position(|v| !v.is_finite()) {
            return Err(ImageError::NonFinite {
                kind: s.kind,
                index,
            });
        }
        *slot = Some(view);
    }
    Ok(Sections {
        ensemble,
        aleatoric,
        actor,
        grbal,
        quant,
        target,
    })
}

/// Checks a version-4 integer section against the architecture: ReLU, `particles` encodings of the
/// architecture's shape, each one sound ([`crate::model::quant::check_net`]).
fn check_quant<'a>(arch: &Arch, data: &'a [u8]) -> Result<&'a [u8], ImageError> {
    use crate::model::quant::{check_net, net_len};
    let (i, w, d, o) = (
        usize::from(arch.input_dim),
        usize::from(arch.width),
        usize::from(arch.depth),
        usize::from(arch.output_dim),
    );
    let invalid = |particle: usize, error| ImageError::InvalidQuant {
        particle: particle as u16,
        error,
    };
    if arch.activation != crate::model::arch::Activation::Relu {
        return Err(invalid(0, crate::model::quant::QuantError::Activation));
    }
    let len = net_len(i, w, d, o);
    if Some(data.len()) != usize::from(arch.particles).checked_mul(len) {
        return Err(ImageError::SizeMismatch);
    }
    for (p, net) in data.chunks(len.max(1)).enumerate() {
        check_net(net, i, w, d, o).map_err(|e| invalid(p, e))?;
    }
    Ok(data)
}
