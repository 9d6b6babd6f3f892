//! The host's side of the serial protocol (feature `std`), over any byte stream: a Unix socket that the
//! simulator or QEMU opens, a pty, or the car's serial device.
//!
//! [`Link::request`] sends one request and returns the answer with the same sequence number. A lost,
//! corrupted or refused-as-corrupted exchange is resent as the very same frame (the car answers a resend
//! without acting twice, see [`crate::link::protocol`]), up to [`Link::retries`] times, each attempt waiting
//! [`Link::timeout`]. On top: [`Link::flash`] (chunks, commit, activate), [`Link::pull_logs`] (every record
//! held, batch by batch, with the gaps reported) and [`Link::status`].

// Host-only (feature `std`): the slicing below is bounded by construction, and a panic here is not a
// car's panic. The car-side code keeps the crate's no-indexing rule.
#![allow(clippy::indexing_slicing)]

use std::io::{ErrorKind, Read, Write};
use std::path::Path;
use std::time::{Duration, Instant};

use crate::image::format::IMAGE_CRC;
use crate::link::log::Transition;
use crate::link::protocol::{
    FrameReader, MAX_CHUNK, MAX_FRAME, MAX_LOG_BATCH, MAX_WIRE, Refusal, Request, Response, Status,
    decode_frame, encode_frame,
};

/// Why an exchange failed.
#[derive(Debug)]
#[non_exhaustive]
pub enum LinkError {
    /// Reading or writing the stream failed.
    Io(std::io::Error),
    /// No valid answer after every retry.
    NoAnswer {
        /// Attempts made.
        attempts: u32,
        /// Whether not one byte came back: nothing on the other end answers, or another program reads the
        /// answers (the port is busy).
        silent: bool,
    },
    /// The car refused the request.
    Refused(Refusal),
    /// The car answered with a message that does not fit the request.
    Unexpected(Box<Response>),
    /// The request does not fit a frame.
    TooLong,
}

impl std::fmt::Display for LinkError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            LinkError::Io(e) => write!(f, "serial link: {e}"),
            LinkError::NoAnswer {
                attempts,
                silent: false,
            } => write!(f, "no valid answer from the car after {attempts} attempts"),
            LinkError::NoAnswer { attempts, .. } => write!(
                f,
                "not one byte from the car after {attempts} attempts: it is off or on another port, or the \
                 port is busy (another program, such as a second pacoh or a serial monitor, reads it)"
            ),
            LinkError::Refused(r) => write!(f, "the car refused: {r}"),
            LinkError::Unexpected(r) => write!(f, "unexpected answer from the car: {r:?}"),
            LinkError::TooLong => f.write_str("request too long for one frame"),
        }
    }
}

impl std::error::Error for LinkError {}

impl From<std::io::Error> for LinkError {
    fn from(e: std::io::Error) -> Self {
        LinkError::Io(e)
    }
}

/// Counters of what went wrong on the way (and was repaired).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LinkStats {
    /// Requests sent again.
    pub resends: u32,
    /// Answers dropped because they did not decode.
    pub bad_frames: u32,
    /// Bytes received.
    pub bytes_received: u64,
}

/// Records pulled from the car.
#[derive(Clone, Debug, PartialEq)]
pub struct Pulled {
    /// The records, consecutive sequence numbers except where records were lost.
    pub records: Vec<Transition>,
    /// Records lost on the car (overflow) between the first one wanted and the last one received.
    pub missing: u32,
    /// The sequence number to pull from next time.
    pub next_seq: u32,
}

/// The host end of a link over a byte stream `S`.
pub struct Link<S> {
    stream: S,
    reader: FrameReader,
    seq: u32,
    /// How long one attempt waits for its answer.
    pub timeout: Duration,
    /// Resends after the first attempt.
    pub retries: u32,
    /// What went wrong and was repaired.
    pub stats: LinkStats,
}

/// A byte stream in both directions.
pub trait Stream: Read + Write + Send {}
impl<T: Read + Write + Send> Stream for T {}

/// Opens `path`: a Unix socket (connect) or a character device / pty (read + write; configure a real serial
/// port first, e.g. `stty -F /dev/ttyUSB0 raw 115200 min 0 time 1`, so that reads return).
pub fn open_port(path: &Path) -> std::io::Result<Box<dyn Stream>> {
    use std::os::unix::fs::FileTypeExt;
    let meta = std::fs::metadata(path)?;
    if meta.file_type().is_socket() {
        let s = std::os::unix::net::UnixStream::connect(path)?;
        s.set_read_timeout(Some(Duration::from_millis(20)))?;
        Ok(Box::new(s))
    } else if meta.file_type().is_char_device() {
        let f = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .open(path)?;
        Ok(Box::new(f))
    } else {
        Err(std::io::Error::new(
            ErrorKind::InvalidInput,
            format!(
                "{} is neither a Unix socket nor a serial device",
                path.display()
            ),
        ))
    }
}

impl<S: Read + Write> Link<S> {
    /// A link whose first request gets sequence number `first_seq` (pick it at random per session, so
    /// that a new session is never taken for a resend of the previous one's last request).
    pub fn new(stream: S, first_seq: u32) -> Self {
        Self {
            stream,
            reader: FrameReader::new(),
            seq: first_seq,
            timeout: Duration::from_millis(500),
            retries: 5,
            stats: LinkStats::default(),
        }
    }

    /// The stream.
    pub fn stream_mut(&mut self) -> &mut S {
        &mut self.stream
    }

    /// Sends `req` and returns the car's answer (a refusal is an answer here, see [`Link::call`]).
    pub fn request(&mut self, req: &Request<'_>) -> Result<Response, LinkError> {
        let seq = self.seq;
        self.seq = self.seq.wrapping_add(1);
        let mut scratch = vec![0u8; MAX_FRAME];
        let mut wire = vec![0u8; MAX_WIRE + 1];
        // A leading delimiter ends whatever partial frame the car may hold from an earlier failure.
        let n =
            encode_frame(seq, req, &mut scratch, &mut wire[1..]).map_err(|_| LinkError::TooLong)?;
        let frame = &wire[..n + 1];
        let attempts = self.retries + 1;
        let received = self.stats.bytes_received;
        for attempt in 0..attempts {
            if attempt > 0 {
                self.stats.resends += 1;
            }
            self.stream.write_all(frame)?;
            self.stream.flush()?;
            if let Some(resp) = self.await_answer(seq)? {
                return Ok(resp);
            }
        }
        Err(LinkError::NoAnswer {
            attempts,
            silent: self.stats.bytes_received == received,
        })
    }

    /// Waits for the answer to `seq`; `None` on timeout or a `BadFrame` answer (resend).
    fn await_answer(&mut self, seq: u32) -> Result<Option<Response>, LinkError> {
        let deadline = Instant::now() + self.timeout;
        let mut buf = [0u8; 512];
        while Instant::now() < deadline {
            let n = match self.stream.read(&mut buf) {
                Ok(0) => {
                    std::thread::sleep(Duration::from_millis(1));
                    continue;
                }
                Ok(n) => {
                    self.stats.bytes_received += n as u64;
                    n
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted
                    ) =>
                {
                    continue;
                }
                Err(e) => return Err(e.into()),
            };
            for &b in &buf[..n] {
                let Some(frame) = self.reader.push(b) else {
                    continue;
                };
                match frame.and_then(decode_frame::<Response>) {
                    Ok((s, Response::Refused(Refusal::BadFrame))) if s == u32::MAX => {
                        return Ok(None);
                    }
                    Ok((s, resp)) if s == seq => return Ok(Some(resp)),
                    Ok(_) => {} // a late answer to an earlier attempt
                    Err(_) => self.stats.bad_frames += 1,
                }
            }
        }
        Ok(None)
    }

    /// Sends `req`; a refusal becomes [`LinkError::Refused`].
    pub fn call(&mut self, req: &Request<'_>) -> Result<Response, LinkError> {
        match self.request(req)? {
            Response::Refused(r) => Err(LinkError::Refused(r)),
            r => Ok(r),
        }
    }

    fn ack(&mut self, req: &Request<'_>) -> Result<(), LinkError> {
        match self.call(req)? {
            Response::Ack => Ok(()),
            r => Err(LinkError::Unexpected(Box::new(r))),
        }
    }

    /// The car's status.
    pub fn status(&mut self) -> Result<Status, LinkError> {
        match self.call(&Request::Status)? {
            Response::Status(s) => Ok(s),
            r => Err(LinkError::Unexpected(Box::new(r))),
        }
    }

    /// Flashes `image` into the inactive slot, commits and activates it; `progress(bytes sent, total)`
    /// after each chunk.
    pub fn flash(
        &mut self,
        image: &[u8],
        mut progress: impl FnMut(usize, usize),
    ) -> Result<(), LinkError> {
        let len = u32::try_from(image.len()).map_err(|_| LinkError::TooLong)?;
        self.ack(&Request::FlashBegin {
            len,
            crc: IMAGE_CRC.checksum(image),
        })?;
        let mut offset = 0usize;
        while offset < image.len() {
            let end = (offset + MAX_CHUNK).min(image.len());
            let req = Request::FlashChunk {
                offset: offset as u32,
                data: &image[offset..end],
            };
            match self.call(&req) {
                Ok(Response::Ack) => offset = end,
                // The chunk arrived but its acknowledgement did not, and the car forgot it had answered:
                // carry on from where the car is.
                Err(LinkError::Refused(Refusal::BadOffset { expected }))
                    if expected as usize == end =>
                {
                    offset = end
                }
                Ok(r) => return Err(LinkError::Unexpected(Box::new(r))),
                Err(e) => return Err(e),
            }
            progress(offset, image.len());
        }
        self.ack(&Request::FlashCommit)?;
        self.ack(&Request::Activate)
    }

    /// Pulls every record with sequence number `≥ from_seq` that the car holds.
    pub fn pull_logs(&mut self, from_seq: u32) -> Result<Pulled, LinkError> {
        let mut records: Vec<Transition> = Vec::new();
        let mut want = from_seq;
        let mut missing = 0u32;
        loop {
            let batch = match self.call(&Request::PullLogs {
                from_seq: want,
                max: MAX_LOG_BATCH as u8,
            })? {
                Response::Logs(b) => b,
                r => return Err(LinkError::Unexpected(Box::new(r))),
            };
            let Some(first) = batch.records.first() else {
                return Ok(Pulled {
                    records,
                    missing,
                    next_seq: want,
                });
            };
            if first.seq < want {
                return Err(LinkError::Unexpected(Box::new(Response::Logs(batch))));
            }
            missing += first.seq - want;
            for t in &batch.records {
                if t.seq < want {
                    return Err(LinkError::Unexpected(Box::new(Response::Logs(
                        batch.clone(),
                    ))));
                }
                want = t.seq.saturating_add(1);
            }
            records.extend(batch.records);
        }
    }

    /// Tells the car it may free the records below `upto_seq`.
    pub fn release_logs(&mut self, upto_seq: u32) -> Result<(), LinkError> {
        self.ack(&Request::ReleaseLogs { upto_seq })
    }
}
