//! The serial protocol between the host (`pacoh flash`, `pull-logs`, `status`, the experiment runner) and the
//! car (its firmware, the virtual MCU, or the Cortex-M build under QEMU).
//!
//! ## Framing
//!
//! ```text
//! wire frame = COBS( postcard(Envelope { seq: u32, body }) ++ CRC-32C(that postcard, little-endian) ) ++ 0x00
//! ```
//!
//! A `0x00` ends every frame (COBS leaves none inside). A frame whose COBS code, CRC, postcard or length is
//! wrong is dropped whole and reported as a [`FrameError`]; nothing in it is acted upon.
//!
//! ## Exchanges
//!
//! The host sends one [`Request`] at a time and waits for the [`Response`] that carries the same `seq`. If the
//! answer is lost or corrupted it resends the very same frame; the car keeps its last answer and, for a request
//! frame identical to the last one (same `seq`, same bytes), sends that answer again **without acting twice**
//! (a chunk is never written twice, an episode never started twice). A new request uses the next `seq`.
//!
//! Flashing: [`Request::FlashBegin`] (erases the inactive slot), [`Request::FlashChunk`]s in order (each
//! acknowledged; an out-of-order offset is refused with the offset expected, so the host can resume),
//! [`Request::FlashCommit`] (checks the CRC of the whole image and validates it, then marks the slot newest),
//! [`Request::Activate`] (boot selection again: the newest valid slot becomes the running model). See
//! [`crate::device::flash`] for why an interrupted flash cannot brick the car.
//!
//! Logs: [`Request::PullLogs`] from a sequence number returns the records held from there on, a batch at a
//! time, with the first sequence number actually held, so a gap (records dropped by overflow) is visible;
//! [`Request::ReleaseLogs`] frees what the host has stored.
//!
//! ```
//! use pacoh_core::link::protocol::{decode_frame, encode_frame, FrameReader, Request, MAX_WIRE};
//! let mut wire = [0u8; MAX_WIRE];
//! let mut scratch = [0u8; pacoh_core::link::protocol::MAX_FRAME];
//! let n = encode_frame(7, &Request::Status, &mut scratch, &mut wire).unwrap();
//! let mut reader = FrameReader::new();
//! let mut got = None;
//! for &b in &wire[..n] {
//!     if let Some(frame) = reader.push(b) {
//!         let (seq, req) = decode_frame::<Request<'_>>(frame.unwrap()).unwrap();
//!         got = Some((seq, req == Request::Status));
//!     }
//! }
//! assert_eq!(got, Some((7, true)));
//! ```

use serde::{Deserialize, Serialize};

use crate::image::format::IMAGE_CRC;
use crate::link::cobs;
use crate::{
    control::{ActionVec, ObsVec},
    link::log::Transition,
};

/// Most bytes of one frame before COBS (postcard envelope + 4-byte CRC).
pub const MAX_FRAME: usize = 1024;
/// Most bytes of one frame on the wire (COBS-encoded, with its `0x00` delimiter).
pub const MAX_WIRE: usize = cobs::max_encoded_len(MAX_FRAME) + 1;
/// Most image bytes in one [`Request::FlashChunk`].
pub const MAX_CHUNK: usize = 512;
/// Most records in one [`LogBatch`].
pub const MAX_LOG_BATCH: usize = 8;

/// How the car chooses actions during an episode.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[non_exhaustive]
pub enum PolicyKind {
    /// All actions zero.
    Zero,
    /// Colored-noise exploration ([`crate::control::noise`]): exponent `beta` (|β| ≤ [`crate::control::noise::MAX_BETA`]), each
    /// action dimension scaled by `scale` and clipped to [−1, 1].
    Random {
        /// Power-law exponent of the noise (2 ≈ Brownian).
        beta: f32,
        /// Standard deviation of the noise before clipping.
        scale: f32,
    },
    /// A fixed open-loop excitation: action `i` at step `t` is `0.8·sin(2π·t/(40 + 17·i) + i)`; the same in
    /// every episode (for checks against logs and other simulators).
    Scripted,
    /// Plan every action on the active model image (iCEM on its ensemble, [`crate::device::firmware::ModelPolicy`]):
    /// optimistic with `beta` > 0, greedy with `beta` = 0.
    Model {
        /// Optimism β (≥ 0).
        beta: f32,
    },
}

/// A request from the host.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[non_exhaustive]
pub enum Request<'a> {
    /// Report [`Status`].
    Status,
    /// Start an episode with `policy`, randomness from `seed`, at most `max_steps` steps.
    StartEpisode {
        /// The policy.
        policy: PolicyKind,
        /// Seed of the policy's randomness.
        seed: u64,
        /// Step limit.
        max_steps: u32,
    },
    /// End the running episode now.
    StopEpisode,
    /// Send the records with sequence number ≥ `from_seq`, at most `max` (capped at [`MAX_LOG_BATCH`]).
    PullLogs {
        /// First sequence number wanted.
        from_seq: u32,
        /// Most records wanted.
        max: u8,
    },
    /// Free the records with sequence number < `upto_seq`.
    ReleaseLogs {
        /// One past the last record stored by the host.
        upto_seq: u32,
    },
    /// Start writing an image of `len` bytes whose CRC-32C is `crc` into the inactive slot (erases it).
    FlashBegin {
        /// Image length in bytes.
        len: u32,
        /// CRC-32C of the whole image.
        crc: u32,
    },
    /// Write `data` at `offset` of the image being flashed (offsets must follow each other).
    FlashChunk {
        /// Byte offset in the image.
        offset: u32,
        /// At most [`MAX_CHUNK`] bytes.
        data: &'a [u8],
    },
    /// Check and validate the written image, then mark its slot as the newest.
    FlashCommit,
    /// Re-run boot selection: the newest valid slot becomes the active model.
    Activate,
    /// Hardware-in-the-loop control step: the plant runs elsewhere and sends the observation; the answer is
    /// [`Response::Action`]. With `last`, the episode ends with this observation (answered by an action of
    /// zeros).
    ControlStep {
        /// The observation.
        obs: ObsVec,
        /// This observation ends the episode.
        last: bool,
    },
}

/// Flash slot state as reported in [`Status`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct SlotStatus {
    /// The slot holds a committed image that validates.
    pub valid: bool,
    /// Its generation (higher = newer); 0 when not valid.
    pub generation: u32,
    /// Its image length.
    pub len: u32,
    /// Its image CRC-32C.
    pub crc: u32,
}

/// What the car reports about itself.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Status {
    /// Observation dimension of the plant it controls.
    pub obs_dim: u8,
    /// Action dimension.
    pub action_dim: u8,
    /// Control period in microseconds.
    pub control_period_us: u32,
    /// An episode is running.
    pub running: bool,
    /// Current (or last) episode counter.
    pub episode: u32,
    /// Steps of the current (or last) episode.
    pub step: u32,
    /// Oldest log record held.
    pub log_oldest: u32,
    /// Sequence number of the next record.
    pub log_next: u32,
    /// Records lost to overflow since boot.
    pub log_dropped: u32,
    /// Log capacity in records.
    pub log_capacity: u32,
    /// Slot that booted (0 = A, 1 = B), `None` without a valid image.
    pub active_slot: Option<u8>,
    /// Both slots.
    pub slots: [SlotStatus; 2],
    /// Bytes per slot available to an image.
    pub slot_capacity: u32,
}

/// A batch of log records.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LogBatch {
    /// Sequence number of the oldest record the car holds (> the requested one means records were lost).
    pub oldest_seq: u32,
    /// Sequence number the next record will get.
    pub next_seq: u32,
    /// Records lost to overflow since boot.
    pub dropped: u32,
    /// The records, consecutive, oldest first.
    pub records: heapless::Vec<Transition, MAX_LOG_BATCH>,
}

/// Why the car refused a request. Nothing was changed, except that a refused chunk or commit (`CrcMismatch`,
/// `ImageRejected`, `FlashFault`) ends the transfer: the inactive slot stays invalid and the running image is
/// untouched.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[non_exhaustive]
pub enum Refusal {
    /// An episode is running (flashing and activation wait for it to end).
    Busy,
    /// No episode is running.
    NotRunning,
    /// A chunk or commit without a `FlashBegin`.
    NotFlashing,
    /// The chunk does not continue the image; `expected` is the next offset wanted.
    BadOffset {
        /// Offset expected.
        expected: u32,
    },
    /// The image does not fit the slot, or a chunk runs past its declared length.
    TooLong {
        /// Most bytes allowed.
        max: u32,
    },
    /// Commit before every byte arrived.
    Incomplete {
        /// Bytes written so far.
        written: u32,
    },
    /// The CRC of the written bytes differs from the one announced.
    CrcMismatch {
        /// CRC announced in `FlashBegin`.
        expected: u32,
        /// CRC of what was written.
        found: u32,
    },
    /// The image does not validate (or is for another architecture): the code of
    /// [`crate::ImageError::code`].
    ImageRejected {
        /// Error code.
        code: heapless::String<24>,
    },
    /// The flash reported an error.
    FlashFault,
    /// No active model image this car can plan with.
    NoModel,
    /// The request is malformed (dimension mismatch, too many records asked...).
    BadRequest,
    /// The request frame could not be decoded (bad CRC, COBS, postcard): resend it.
    BadFrame,
}

impl core::fmt::Display for Refusal {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Refusal::Busy => f.write_str("an episode is running"),
            Refusal::NotRunning => f.write_str("no episode is running"),
            Refusal::NotFlashing => f.write_str("no flash transfer in progress"),
            Refusal::BadOffset { expected } => {
                write!(f, "chunk out of order (next offset expected {expected})")
            }
            Refusal::TooLong { max } => write!(f, "image longer than the slot ({max} bytes)"),
            Refusal::Incomplete { written } => {
                write!(f, "image incomplete: only {written} bytes written")
            }
            Refusal::CrcMismatch { expected, found } => write!(
                f,
                "image CRC mismatch after transfer: expected {expected:#010x}, found {found:#010x}"
            ),
            Refusal::ImageRejected { code } => write!(f, "the car rejected the image: {code}"),
            Refusal::FlashFault => f.write_str("flash write failed"),
            Refusal::NoModel => f.write_str("no active model image this car can plan with"),
            Refusal::BadRequest => f.write_str("malformed request"),
            Refusal::BadFrame => f.write_str("request frame corrupted"),
        }
    }
}

/// The car's answer.
// No heap on the car: a log batch is built in place on the stack, once per request.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[non_exhaustive]
pub enum Response {
    /// Done.
    Ack,
    /// Refused; nothing changed.
    Refused(Refusal),
    /// The status.
    Status(Status),
    /// Log records.
    Logs(LogBatch),
    /// The action for a [`Request::ControlStep`].
    Action(ActionVec),
}

/// Every frame: a sequence number and a message.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Envelope<T> {
    /// Sequence number (the answer carries the request's).
    pub seq: u32,
    /// The message.
    pub body: T,
}

/// Why a frame was dropped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum FrameError {
    /// More than [`MAX_WIRE`] bytes before a delimiter (the rest up to the next `0x00` is skipped).
    Overflow,
    /// The COBS encoding is broken.
    Cobs(cobs::CobsError),
    /// Shorter than a CRC.
    TooShort,
    /// The CRC does not match: the bytes were corrupted.
    Crc {
        /// CRC in the frame.
        stored: u32,
        /// CRC of the bytes.
        computed: u32,
    },
    /// The CRC matches but the message does not decode (another protocol version?).
    Message,
    /// The message does not fit [`MAX_FRAME`].
    TooLong,
}

impl core::fmt::Display for FrameError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            FrameError::Overflow => write!(f, "frame longer than {MAX_WIRE} bytes"),
            FrameError::Cobs(e) => write!(f, "{e}"),
            FrameError::TooShort => f.write_str("frame shorter than its CRC"),
            FrameError::Crc { stored, computed } => write!(
                f,
                "frame CRC mismatch (stored {stored:#010x}, computed {computed:#010x})"
            ),
            FrameError::Message => f.write_str("frame does not hold a message of this protocol"),
            FrameError::TooLong => write!(f, "message longer than {MAX_FRAME} bytes"),
        }
    }
}

impl core::error::Error for FrameError {}

/// Encodes `body` with `seq` into `wire` (COBS + delimiter), using `scratch` (≥ [`MAX_FRAME`] bytes) for
/// the plain frame; returns the wire length.
pub fn encode_frame<T: Serialize>(
    seq: u32,
    body: &T,
    scratch: &mut [u8],
    wire: &mut [u8],
) -> Result<usize, FrameError> {
    let msg = scratch
        .get_mut(..MAX_FRAME - 4)
        .ok_or(FrameError::TooLong)?;
    let n = postcard::to_slice(&Envelope { seq, body }, msg)
        .map_err(|_| FrameError::TooLong)?
        .len();
    let crc = IMAGE_CRC.checksum(scratch.get(..n).ok_or(FrameError::TooLong)?);
    scratch
        .get_mut(n..n + 4)
        .ok_or(FrameError::TooLong)?
        .copy_from_slice(&crc.to_le_bytes());
    let plain = scratch.get(..n + 4).ok_or(FrameError::TooLong)?;
    let w = cobs::encode(plain, wire).map_err(|_| FrameError::TooLong)?;
    *wire.get_mut(w).ok_or(FrameError::TooLong)? = 0;
    Ok(w + 1)
}

/// Decodes a frame's plain bytes (as [`FrameReader`] returns them: CRC checked and stripped) into its
/// sequence number and message.
pub fn decode_frame<'a, T: Deserialize<'a>>(plain: &'a [u8]) -> Result<(u32, T), FrameError> {
    let (env, rest): (Envelope<T>, _) =
        postcard::take_from_bytes(plain).map_err(|_| FrameError::Message)?;
    if !rest.is_empty() {
        return Err(FrameError::Message);
    }
    Ok((env.seq, env.body))
}

/// Splits a byte stream into frames: feed it bytes, get each frame's checked plain bytes.
#[derive(Clone, Debug)]
pub struct FrameReader {
    wire: [u8; MAX_WIRE],
    len: usize,
    overflow: bool,
    plain: [u8; MAX_FRAME],
}

impl Default for FrameReader {
    fn default() -> Self {
        Self::new()
    }
}

impl FrameReader {
    /// An empty reader.
    pub const fn new() -> Self {
        Self {
            wire: [0; MAX_WIRE],
            len: 0,
            overflow: false,
            plain: [0; MAX_FRAME],
        }
    }

    /// Feeds one byte; at a delimiter returns the frame's plain bytes (envelope without the CRC) or why it
    /// was dropped. Empty frames (two delimiters in a row) are skipped silently: senders may send a `0x00`
    /// first to flush a receiver's partial frame.
    pub fn push(&mut self, byte: u8) -> Option<Result<&[u8], FrameError>> {
        if byte != 0 {
            if let Some(slot) = self.wire.get_mut(self.len) {
                *slot = byte;
                self.len += 1;
            } else {
                self.overflow = true;
            }
            return None;
        }
        let len = core::mem::take(&mut self.len);
        if core::mem::take(&mut self.overflow) {
            return Some(Err(FrameError::Overflow));
        }
        if len == 0 {
            return None;
        }
        Some(self.finish(len))
    }

    /// Bytes received since the last delimiter (a frame in progress, or garbage).
    pub fn pending(&self) -> usize {
        self.len
    }

    fn finish(&mut self, len: usize) -> Result<&[u8], FrameError> {
        let wire = self.wire.get(..len).ok_or(FrameError::Overflow)?;
        let n = cobs::decode(wire, &mut self.plain).map_err(|e| match e {
            cobs::CobsError::BufferTooSmall => FrameError::TooLong,
            e => FrameError::Cobs(e),
        })?;
        let body_len = n.checked_sub(4).ok_or(FrameError::TooShort)?;
        let (body, crc) = self
            .plain
            .get(..n)
            .ok_or(FrameError::TooLong)?
            .split_at(body_len);
        let mut stored = [0u8; 4];
        stored.copy_from_slice(crc);
        let stored = u32::from_le_bytes(stored);
        let computed = IMAGE_CRC.checksum(body);
        if stored != computed {
            return Err(FrameError::Crc { stored, computed });
        }
        Ok(body)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn wire_of<T: Serialize>(seq: u32, body: &T) -> Vec<u8> {
        let mut scratch = [0u8; MAX_FRAME];
        let mut wire = [0u8; MAX_WIRE];
        let n = encode_frame(seq, body, &mut scratch, &mut wire).unwrap();
        wire[..n].to_vec()
    }

    fn read_all(bytes: &[u8]) -> Vec<Result<Vec<u8>, FrameError>> {
        let mut r = FrameReader::new();
        bytes
            .iter()
            .filter_map(|&b| r.push(b).map(|f| f.map(<[u8]>::to_vec)))
            .collect()
    }

    fn sample_requests() -> Vec<Request<'static>> {
        static DATA: [u8; MAX_CHUNK] = [0xA5; MAX_CHUNK];
        vec![
            Request::Status,
            Request::StartEpisode {
                policy: PolicyKind::Random {
                    beta: 2.0,
                    scale: 0.5,
                },
                seed: u64::MAX,
                max_steps: 200,
            },
            Request::StopEpisode,
            Request::PullLogs {
                from_seq: 123_456,
                max: 8,
            },
            Request::ReleaseLogs { upto_seq: 9 },
            Request::FlashBegin {
                len: 55_652,
                crc: 0xDEAD_BEEF,
            },
            Request::FlashChunk {
                offset: 1024,
                data: &DATA,
            },
            Request::FlashCommit,
            Request::Activate,
            Request::ControlStep {
                obs: ObsVec::from_slice(&[1.0, -2.0, 0.5]).unwrap(),
                last: true,
            },
        ]
    }

    #[test]
    fn every_request_round_trips() {
        for (i, req) in sample_requests().into_iter().enumerate() {
            let wire = wire_of(i as u32, &req);
            assert_eq!(wire.iter().filter(|&&b| b == 0).count(), 1);
            let frames = read_all(&wire);
            assert_eq!(frames.len(), 1);
            let plain = frames[0].clone().unwrap();
            let (seq, got): (u32, Request<'_>) = decode_frame(&plain).unwrap();
            assert_eq!((seq, got), (i as u32, req));
        }
    }

    #[test]
    fn the_largest_responses_fit_a_frame() {
        let t = Transition::new(
            u32::MAX,
            u32::MAX,
            &[f32::MAX; 8],
            &[1.0; 4],
            &[-1.0; 8],
            true,
        )
        .unwrap();
        let mut records = heapless::Vec::new();
        for _ in 0..MAX_LOG_BATCH {
            records
                .push(Transition {
                    seq: u32::MAX,
                    ..t.clone()
                })
                .unwrap();
        }
        let batch = Response::Logs(LogBatch {
            oldest_seq: u32::MAX,
            next_seq: u32::MAX,
            dropped: u32::MAX,
            records,
        });
        let wire = wire_of(u32::MAX, &batch);
        let plain = read_all(&wire).remove(0).unwrap();
        let (_, got): (u32, Response) = decode_frame(&plain).unwrap();
        assert_eq!(got, batch);
        let status = Response::Status(Status {
            obs_dim: 8,
            action_dim: 4,
            control_period_us: u32::MAX,
            running: true,
            episode: u32::MAX,
            step: u32::MAX,
            log_oldest: u32::MAX,
            log_next: u32::MAX,
            log_dropped: u32::MAX,
            log_capacity: u32::MAX,
            active_slot: Some(1),
            slots: [SlotStatus {
                valid: true,
                generation: u32::MAX,
                len: u32::MAX,
                crc: u32::MAX,
            }; 2],
            slot_capacity: u32::MAX,
        });
        assert!(wire_of(0, &status).len() < MAX_WIRE);
    }

    #[test]
    fn corrupted_frames_are_detected() {
        let wire = wire_of(3, &Request::FlashCommit);
        // Every single-bit flip of every non-delimiter byte is caught (CRC-32C detects all 1-bit errors);
        // a flip that makes a zero byte splits the frame, and both halves are refused.
        for i in 0..wire.len() - 1 {
            for bit in 0..8 {
                let mut w = wire.clone();
                w[i] ^= 1 << bit;
                for f in read_all(&w) {
                    assert!(f.is_err(), "byte {i} bit {bit} accepted");
                }
            }
        }
        // Truncated: the frame is cut and the next one starts.
        let mut cut = wire[..wire.len() / 2].to_vec();
        cut.push(0);
        assert!(read_all(&cut)[0].is_err());
    }

    #[test]
    fn a_good_frame_after_garbage_is_read() {
        let mut bytes = vec![0x55u8; MAX_WIRE + 10];
        bytes.push(0);
        bytes.extend_from_slice(&[1, 2, 3, 0]);
        bytes.extend(wire_of(9, &Request::Status));
        let frames = read_all(&bytes);
        assert_eq!(frames[0], Err(FrameError::Overflow));
        assert!(frames[1].is_err());
        let (seq, req): (u32, Request<'_>) = decode_frame(frames[2].as_ref().unwrap()).unwrap();
        assert_eq!((seq, req), (9, Request::Status));
    }

    proptest! {
        #[test]
        fn reader_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..3000)) {
            let mut r = FrameReader::new();
            for b in bytes {
                if let Some(Ok(plain)) = r.push(b) {
                    let _ = decode_frame::<Request<'_>>(plain);
                    let _ = decode_frame::<Response>(plain);
                }
            }
        }
    }
}
